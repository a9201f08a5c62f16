"""Typed configurations of the vision planner: ``tiny`` and ``base``, as VAD-Tiny and VAD-Base.

They differ where VAD's sizes differ (backbone width, BEV grid, query and layer counts); Base
should cost about 4x Tiny per frame (the paper: 224.3 vs 59.5 ms). A checkpoint stores its
config as a plain dict and ``PlannerConfig(**d)`` rebuilds it, so a model rebuilds alone.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass(frozen=True)
class LossWeights:
    """The one place the loss weights live; the criterion returns its losses unweighted."""

    plan_l1: float = 1.0
    plan_collision: float = 0.5
    plan_boundary: float = 0.5
    plan_direction: float = 0.2
    agent_cls: float = 1.0
    agent_box: float = 0.5
    agent_vel: float = 0.2
    agent_motion: float = 0.3
    map_cls: float = 1.0
    map_points: float = 0.5
    bev_agents: float = 1.0  # dense auxiliary heads: they make the BEV features converge fast
    bev_map: float = 1.0
    ego_motion: float = 1.0  # visual odometry against the ego's own track (it tunes a temperature)


@dataclass(frozen=True)
class PlannerConfig:
    name: str = "tiny"
    image_size: tuple[int, int] = (96, 160)  # H, W of each camera image the network sees
    channels: tuple[int, ...] = (16, 32, 64, 128)  # backbone stages, strides 2, 4, 8, 16
    dim: int = 128  # token width of BEV, agent, map and ego tokens
    bev_size: tuple[int, int] = (20, 10)  # BEV grid (x cells, y cells) over 60 m x 30 m
    pillar_heights: tuple[float, ...] = (0.4, 1.2, 2.2)  # m, points lifted per BEV cell
    lift_subdiv: int = 1  # pillars per cell side: s x s, folded by a learned patch embedding
    lift_mix_heights: bool = False  # a learned mix of the pillar's heights instead of their mean
    bev_layers: int = 1  # BEV self-attention layers
    agent_queries: int = 24
    heatmap_queries: bool = False  # agent queries seeded at the dense heatmap's peaks (heatmap_queries.py)
    agent_reads_bev: bool = False  # each agent token adds the BEV at its predicted centre (bev_readout.py)
    agent_refine: int = 0  # agent decoder layers biased towards their last estimate (agent_refine.py)
    agent_image_lookup: bool = False  # refinement layers sample the cameras at their query (image_lookup.py)
    map_queries: int = 16
    map_points: int = 20
    decoder_layers: int = 1
    planner_layers: int = 1
    heads: int = 4
    modes: int = 3  # one trajectory per driving command
    waypoints: int = 6
    use_ego_status: bool = False  # the paper's "+" variants
    temporal: bool = True
    prev_bev_drop: float = 0.5  # training: chance the previous BEV is withheld
    odometry: bool = False  # visual odometry from the ground (model/odometry.py, --odometry); needs temporal
    ground_res: float = 0.5  # m, the odometry's ground map; must divide the BEV cell
    weights: LossWeights = field(default_factory=LossWeights)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PlannerConfig:
        d = dict(d)
        d["weights"] = LossWeights(**d.get("weights", {}))
        for k in ("image_size", "channels", "bev_size", "pillar_heights"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)


TINY = PlannerConfig()
BASE = PlannerConfig(
    name="base",
    channels=(32, 64, 128, 256),
    dim=160,
    bev_size=(30, 15),  # 2 m cells; 40 x 20 cost 6x Tiny in ONNX Runtime, over the 4x budget
    agent_queries=48,
    map_queries=32,
    decoder_layers=3,
    planner_layers=3,
    heads=4,
)
CONFIGS: dict[str, PlannerConfig] = {"tiny": TINY, "base": BASE}
