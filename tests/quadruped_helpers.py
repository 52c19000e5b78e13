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
