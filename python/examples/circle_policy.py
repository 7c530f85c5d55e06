"""The scripted circle of `pp-policy`'s `scripted` backend, written as a Python policy: the end
effector travels a horizontal circle, gripper pointing down, and the gripper closes for the
second half of every lap.

    [policy]
    backend = "python"
    [policy.python]
    policy = "python/examples/circle_policy.py:CirclePolicy"
    options = { center_m = [0.45, 0.0, 0.35], radius_m = 0.05, period_cycles = 60 }
"""

import math

import numpy as np

from pointpolicy import Action, Observation, Policy


class CirclePolicy(Policy):
    def __init__(self, center_m=(0.45, 0.0, 0.35), radius_m=0.05, period_cycles=60):
        if not 0.0 <= radius_m <= 0.3 or period_cycles < 2:
            raise TypeError("radius_m in [0, 0.3] and period_cycles >= 2")
        self.center = np.asarray(center_m, dtype=np.float64)
        self.radius = float(radius_m)
        self.period = int(period_cycles)

    def target(self, k: int):
        """The target of cycle `k` and whether the gripper is closed then."""
        phase = (k % self.period) / self.period
        a = 2.0 * math.pi * phase
        p = self.center + [self.radius * math.cos(a), self.radius * math.sin(a), 0.0]
        return p, phase >= 0.5

    def act(self, obs: Observation) -> Action:
        # The target of the next cycle, as the Rust scripted policy does.
        p, closed = self.target(obs.cycle_id + 1)
        gripper = [1.0 if self.target(obs.cycle_id + 1 + i)[1] else -1.0 for i in range(20)]
        return Action(position_m=p, gripper_close=closed, chunk_gripper=gripper)
