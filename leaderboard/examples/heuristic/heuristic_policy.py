"""An example Python submission for the mixedautonomy leaderboard (see leaderboard/README.md).

The scorer calls ``make_policy(spec)`` once per episode (a fresh sandboxed process), then ``policy.reset(episode)`` (an
opaque episode index, never the seed) and
``policy.act(observations, present)`` at every step whose actions apply (inside recovery windows).
"""

import numpy as np

SPEED, GAP = 35.0, 200.0  # the env's observation scales: m/s and m


class GapKeeper:
    def __init__(self, spec):
        self.low, self.high = spec["accel_bounds"]
        self.features = spec["cav_features"]

    def reset(self, episode):
        pass

    def act(self, observations, present):
        actions = {}
        for agent, obs in observations.items():
            if agent.startswith("cav_"):
                actions[agent] = self._accel(obs) if present[agent] else 0.0
            else:
                actions[agent] = self._switch(obs)
        return actions

    def _accel(self, obs):
        speed, lead_speed, lead_gap = obs[0] * SPEED, obs[1] * SPEED, obs[2] * GAP
        wanted_gap = 5.0 + 2.0 * speed  # m: a 2 s time gap plus a standstill margin
        accel = 0.3 * (lead_gap - wanted_gap) + 0.8 * (lead_speed - speed)
        return float(np.clip(accel, self.low, self.high))

    @staticmethod
    def _switch(obs):
        direction, yellow = int(round(obs[0])), obs[2] > 0.5
        queues = obs[3:7]  # west, south, east, north
        green = queues[[1, 3]].sum() if direction == 0 else queues[[0, 2]].sum()
        red = queues[[0, 2]].sum() if direction == 0 else queues[[1, 3]].sum()
        return int(not yellow and red > green + 0.05)


def make_policy(spec):
    return GapKeeper(spec)
