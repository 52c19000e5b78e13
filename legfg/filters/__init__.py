"""Filters: the literature's estimators, run through the one estimator interface."""

from legfg.filters.slip_ekf import SlipEKF, SlipEKFConfig, calibrate_process_noise, run_batch

__all__ = ["SlipEKF", "SlipEKFConfig", "calibrate_process_noise", "run_batch"]
