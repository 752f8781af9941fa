"""The expert reference as a leaderboard submission: the family's expert
(``mixedautonomy_env.experts.make_expert``, the one ``pz-eval --algo expert`` and the headroom
benchmark run) behind the scorer's protocol (``make_policy(spec)``, ``reset(episode)``,
``act(observations, present)``)."""

import numpy as np

from mixedautonomy_env.experts import make_expert


class ExpertPolicy:
    def __init__(self, spec):
        low, high = spec["accel_bounds"]
        self.expert = make_expert(spec["family"], max_accel=high, max_decel=-low)

    def reset(self, episode):
        pass

    def act(self, observations, present):
        obs = {a: np.asarray(o, np.float32) for a, o in observations.items()}
        out = self.expert(obs)
        return {a: float(v[0]) if isinstance(v, np.ndarray) else int(v) for a, v in out.items()}


def make_policy(spec):
    return ExpertPolicy(spec)
