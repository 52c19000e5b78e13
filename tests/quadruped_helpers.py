"""Shared by the quadruped tests: an odometer that reads the stride lengths from the
truth (the aiding's best case)."""

import numpy as np


class TrueStride:
    """Stride lengths from the truth: ``step(frame)`` returns the horizontal distance of the
    gait period ending at each ``"stride"`` frame."""

    sigma = 0.005

    def __init__(self, ds):
        self.pos = ds.truth["pos"]

    def reset(self):
        self.k = None

    def step(self, frame):
        if frame.kind != "stride":
            return None
        k, self.k = self.k, frame.index
        return None if k is None else float(np.hypot(*(self.pos[frame.index, :2]
                                                        - self.pos[k, :2])))


class TrueIncrement(TrueStride):
    """The whole horizontal displacement of each gait period from the truth,
    ``[forward, lateral]`` in the frame of the mean of its end headings (what an
    :class:`~legfg.filters.legged_odometer.IncrementOdometer` reads at best)."""

    lateral_sigma = 0.005

    def __init__(self, ds):
        super().__init__(ds)
        self.ds = ds

    def step(self, frame):
        from legfg.filters.legged_odometer import _boundary_heading, increment_in_heading_frame

        if frame.kind != "stride":
            return None
        k, self.k = self.k, frame.index
        if k is None:
            return None
        psi = _boundary_heading(self.ds, np.array([k, frame.index]))
        return increment_in_heading_frame(self.pos[frame.index, :2] - self.pos[k, :2], *psi)


class ZeroLateral:
    """A sideways reading of 0 at every gait-period end but the first (where a stride
    odometer reads nothing), with sigma ``sigma``."""

    def __init__(self, sigma):
        self.sigma = sigma

    def reset(self):
        self.seen = False

    def step(self, frame):
        if frame.kind != "stride":
            return None
        seen, self.seen = self.seen, True
        return 0.0 if seen else None
