"""The TS2RLA paper's claims (TS2RLA vs its PPO baseline; Tables 4-12 and Figure 10) as constants, and the
metrics and labels of the study's tables."""

from __future__ import annotations

import dataclasses

SEEN_METRICS = ("crashes", "episode_return", "mean_speed_kmh", "throughput_efficiency", "ttr_s", "nsr",
                "inflow_vph", "outflow_vph")
UNSEEN_METRICS = ("crashes", "episode_return", "mean_speed_kmh", "throughput_efficiency", "inflow_vph", "outflow_vph")
LABELS = {"crashes": "crashes", "episode_return": "average return (AR)", "mean_speed_kmh": "mean speed km/h (AS)",
          "throughput_efficiency": "throughput efficiency (TE)", "ttr_s": "TTR s", "nsr": "NSR",
          "inflow_vph": "inflow veh/h (IF)", "outflow_vph": "outflow veh/h (OF, throughput)",
          "co2_g_per_km": "CO2 g/km", "fuel_ml_per_km": "fuel ml/km", "speed_cv": "speed CV",
          "unrecovered": "unrecovered windows", "window_s": "s in windows"}


@dataclasses.dataclass(frozen=True)
class Claim:
    key: str
    text: str
    source: str
    metric: str
    role: str  # "seen" or "unseen"
    paper: float | tuple[float, float] | None  # % change TS2RLA vs PPO (a range: per-variant extremes)
    sign: int
    headline: bool = True
    note: str = ""


CLAIMS = (
    Claim("rq1_crashes", "crashes on the seen variants", "Table 4", "crashes", "seen", -86.74, -1),
    Claim("rq1_speed", "mean speed on the seen variants", "Table 4", "mean_speed_kmh", "seen", 71.00, +1),
    Claim("rq1_ttr", "time to recovery on the seen variants", "Table 4", "ttr_s", "seen", -27.85, -1,
          note="Table 4's own means (797.36 vs 967.75 s) give -17.6%"),
    Claim("rq1_te", "throughput efficiency on the seen variants", "Table 4", "throughput_efficiency", "seen",
          -11.48, -1, note="TE is None on the closed figure eight (left out)"),
    Claim("rq2_crashes", "crashes on the unseen variants", "Table 10", "crashes", "unseen", -93.8, -1),
    Claim("rq2_throughput", "throughput (outflow) on the unseen variants", "Table 10", "outflow_vph", "unseen",
          55.9, +1, note="Table 8's inflows differ by exactly 1000-1500 veh/h between systems"),
    Claim("rq3_co2", "CO2 per km on the seen variants", "Table 12", "co2_g_per_km", "seen", (-39.26, -21.12), -1),
    Claim("rq1_return", "average return on the seen variants", "Table 4", "episode_return", "seen", 37.32, +1,
          headline=False, note="returns include our crash and twin-gap terms"),
    Claim("rq1_nsr", "successful recoveries on the seen variants", "Table 5", "nsr", "seen", (9.64, 315.79), +1,
          headline=False),
    Claim("rq2_speed", "mean speed on the unseen variants", "Table 10", "mean_speed_kmh", "unseen", 106.6, +1,
          headline=False),
    Claim("rq2_return", "average return on the unseen variants", "Table 10", "episode_return", "unseen", 27.3, +1,
          headline=False),
    Claim("rq3_fuel", "fuel per km on the seen variants", "Table 12", "fuel_ml_per_km", "seen", (-48.17, -30.54), -1,
          headline=False),
    Claim("rq3_flow", "flow (inflow, eq. 15's equity) on the seen variants", "Table 12", "inflow_vph", "seen",
          (39.00, 98.78), +1, headline=False, note="Table 6's inflows differ by exactly 1000 veh/h between systems"),
    Claim("rq3_speed_cv", "speed variation (CV) on the seen variants", "Figure 10", "speed_cv", "seen", None, -1,
          headline=False, note="the paper gives bars only: lower for TS2RLA on most variants"),
)
