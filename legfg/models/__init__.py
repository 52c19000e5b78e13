"""Pure model functions, each returning its value and analytic Jacobians."""
