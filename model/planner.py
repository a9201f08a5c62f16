"""The vision planner (the VAD-style branch of DiMA that plans at inference), top to bottom:

  SceneEncoder
    images (6 views) --backbone--> image features --lift (ego2img, grid_sample)--> BEV
    images (6 views) --ground map, against the previous frame's--> ego motion (model/odometry.py)
    BEV (+ previous BEV) --encoder--> BEV tokens B
    agent queries x B --decoder--> agent tokens A --heads--> boxes, classes, velocities, futures
    map queries   x B --decoder--> map tokens M   --heads--> polylines, classes
  PlanningHead
    ego query (+ ego motion) x [A; M] --planning transformer--> E, P_vis --MLP--> 3 commands x 6 waypoints

``Planner`` is the two in a row. The MLLM's Q-formers read the encoder's BEAM tokens, and dual
mode calls ``PlanningHead.plan_from`` on fused features. Checkpoints written before the split
(flat parameter names) load unchanged: ``upgrade_state_dict`` renames them.

Everything exports to ONNX: no custom ops, no data-dependent Python control flow in forward.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.agent_refine import AgentRefiner
from model.bev_readout import BevReadout
from model.config import PlannerConfig
from model.decoder import DecoderLayer, QueryDecoder, mlp
from model.heatmap_queries import HeatmapQueries
from model.lift import NUM_CAMS, BevLifter
from model.odometry import GroundOdometry
from model.world.labels import RANGE_X, RANGE_Y  # perception range (DESIGN §3): the world's own

AGENT_CLASSES, MAP_CLASSES = 6, 3
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)
PRIOR_BIAS = -4.595  # log(0.01 / 0.99)


def conv_bn(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU())


class Block(nn.Module):
    """A strided conv then a residual conv: one backbone stage."""

    def __init__(self, c_in: int, c_out: int, stride: int):
        super().__init__()
        self.down = conv_bn(c_in, c_out, stride)
        self.conv = nn.Sequential(nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x: Tensor) -> Tensor:
        x = self.down(x)
        return F.relu(x + self.conv(x))


class Backbone(nn.Module):
    """Four stages (strides 2, 4, 8, 16) and a top-down merge into stride-8 features of width dim."""

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        chans = (3, *cfg.channels)
        self.stages = nn.ModuleList(Block(chans[i], chans[i + 1], 2) for i in range(len(cfg.channels)))
        self.lateral = nn.Conv2d(cfg.channels[-2], cfg.dim, 1)
        self.top = nn.Conv2d(cfg.channels[-1], cfg.dim, 1)
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1) * 255.0, persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1) * 255.0, persistent=False)

    def forward(self, images: Tensor) -> Tensor:
        """images uint8 [N, 3, H, W] -> features [N, dim, H/8, W/8]."""
        x = (images.float() - self.mean) / self.std  # normalisation lives in the graph
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        top = F.interpolate(self.top(feats[-1]), size=feats[-2].shape[-2:], mode="nearest")
        return self.lateral(feats[-2]) + top


ENCODER_PARTS = (
    "backbone", "lift", "temporal", "odometry", "bev_encoder", "bev_agent_head", "bev_map_head", "agents",
    "maps", "seeds", "readout", "agent_cls", "agent_box", "agent_vel", "agent_motion", "map_cls", "map_pts",
)  # fmt: skip
# what an encoder study adds to a trained planner (model.train_dima); each starts as a no-op or as
# the mean it replaces, so these are the only weights a study may start without
STUDY_PARTS = (
    "encoder.seeds.", "encoder.lift.fold.", "encoder.lift.mix.", "encoder.readout.", "encoder.refine.",
)  # fmt: skip
HEAD_PARTS = ("motion_embed", "box_pos", "ego_query", "ego_status", "plan_layers", "plan_head")


def upgrade_state_dict(state: dict, prefix: str = "") -> dict:
    """Rename a pre-split planner's flat keys (``backbone.*``) to the split's (``encoder.backbone.*``)."""
    out = {}
    for k, v in state.items():
        name = k[len(prefix) :] if k.startswith(prefix) else None
        part = name.split(".", 1)[0] if name else None
        if part in ENCODER_PARTS:
            k = f"{prefix}encoder.{name}"
        elif part in HEAD_PARTS:
            k = f"{prefix}head.{name}"
        out[k] = v
    return out


def resize_bev_grid(state: dict, bev_size: tuple[int, int]) -> dict:
    """A planner's weights for another BEV grid: the lifter's positional embedding [C, nx, ny]
    resampled bilinearly to ``bev_size`` (the only weight shaped by the grid), so an encoder study
    starts from trained weights rather than from scratch."""
    key = "encoder.lift.pos"
    pos = state[key]
    if tuple(pos.shape[1:]) == tuple(bev_size):
        return state
    resized = F.interpolate(pos.unsqueeze(0), size=tuple(bev_size), mode="bilinear", align_corners=False)
    return state | {key: resized[0]}


class SceneEncoder(nn.Module):
    """Frames -> the BEAM tokens' B, A, M (the ego token E comes from the planning head), the
    perception heads and the next frame's stream state."""

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.dim
        self.backbone = Backbone(cfg)
        self.lift = BevLifter(cfg)
        self.temporal = nn.Conv2d(2 * d + 1, d, 1) if cfg.temporal else None
        if cfg.odometry and not cfg.temporal:
            raise ValueError("odometry compares two frames: it needs temporal=True")
        self.odometry = GroundOdometry(cfg) if cfg.odometry else None
        self.bev_encoder = nn.Sequential(*(Block(d, d, 1) for _ in range(cfg.bev_layers)))
        self.bev_agent_head = nn.Conv2d(d, AGENT_CLASSES, 1)  # dense auxiliary heads
        self.bev_map_head = nn.Conv2d(d, MAP_CLASSES, 1)
        seeded = cfg.heatmap_queries
        self.agents = QueryDecoder(cfg.agent_queries, d, cfg.heads, cfg.decoder_layers, learned=not seeded)
        self.seeds = HeatmapQueries(cfg.agent_queries, d, AGENT_CLASSES, cfg.bev_size) if seeded else None
        self.readout = BevReadout(d) if cfg.agent_reads_bev else None
        refine = cfg.agent_refine
        if cfg.agent_image_lookup and not refine:
            raise ValueError("the image lookup runs in the refinement layers: it needs agent_refine")
        look = cfg.agent_image_lookup
        self.refine = AgentRefiner(refine, cfg.bev_size, self.agents.layers[-1], look) if refine else None
        self.maps = QueryDecoder(cfg.map_queries, d, cfg.heads, cfg.decoder_layers)
        # agent heads: class logits, box (x, y, z, log l, log w, log h, sin, cos), velocity, future offsets
        self.agent_cls = nn.Linear(d, AGENT_CLASSES)
        self.agent_box = mlp(d, 8)
        self.agent_vel = mlp(d, 2)
        self.agent_motion = mlp(d, cfg.waypoints * 2)
        self.map_cls = nn.Linear(d, MAP_CLASSES)
        self.map_pts = mlp(d, cfg.map_points * 2, 2 * d)
        for head in (self.agent_cls, self.map_cls, self.bev_agent_head):
            nn.init.constant_(head.bias, PRIOR_BIAS)  # focal-loss heads start at p = 0.01 (RetinaNet)

    def centres(self, xy: Tensor, ref: Tensor | None) -> Tensor:
        """The box head's first two outputs [B, Qa, 2] -> centres [B, Qa, 2] in metres: anywhere in
        range, or near the cell a seeded query started from (``ref``)."""
        if ref is None:
            return torch.tanh(xy) * xy.new_tensor([RANGE_X, RANGE_Y])
        return self.seeds.place(ref, xy)

    def agent_heads(self, tokens: Tensor, ref: Tensor | None, bev: Tensor | None = None) -> dict[str, Tensor]:
        """The agent heads on tokens [B, Qa, C]: logits, boxes, velocities, futures, and the tokens
        the planner reads (after the readout of ``bev``, when the config has it)."""
        box = self.agent_box(tokens)  # run once: the centres come from its first two outputs
        centres = self.centres(box[..., :2], ref)  # [B, Qa, 2]
        if self.readout is not None and bev is not None:  # the agent reads its own cell
            tokens = self.readout(tokens, centres, bev)
        offsets = self.agent_motion(tokens).reshape(*tokens.shape[:2], self.cfg.waypoints, 2)
        return {
            "tokens": tokens,
            "agent_logits": self.agent_cls(tokens),
            "agent_boxes": torch.cat([centres, box[..., 2:]], -1),
            "agent_vel": self.agent_vel(tokens),
            "agent_future": centres.unsqueeze(2) + offsets.cumsum(2),
        }

    @property
    def state_shape(self) -> tuple[int, int, int]:
        """The stream state's shape without the batch axis (``bev_state``, the next frame's
        ``prev_bev``): the BEV's C channels, then the packed ground map when there is odometry."""
        extra = self.odometry.state_channels if self.odometry is not None else 0
        return (self.cfg.dim + extra, *self.cfg.bev_size)

    def lift_bev(self, images: Tensor, ego2img: Tensor) -> Tensor:
        """This frame's own state, before temporal fusion: images uint8 [B, 6, 3, H, W], ego2img
        [B, 6, 4, 4] -> [B, *state_shape] (the lifted BEV, then the ground map). It is what the
        next frame fuses (``prev_bev``), so a stream and training see the same thing: one frame
        back, never a recursion."""
        return self._lift(images, ego2img)[0]

    def _lift(self, images: Tensor, ego2img: Tensor) -> tuple[Tensor, Tensor]:
        """``lift_bev`` and the backbone's features [B*6, C, H/8, W/8] it lifted."""
        b = images.shape[0]
        h, w = images.shape[-2:]
        feats = self.backbone(images.reshape(b * NUM_CAMS, 3, h, w))  # [B*6, C, h/8, w/8]
        bev = self.lift(feats, ego2img, (h, w))
        if self.odometry is None:
            return bev, feats
        return torch.cat([bev, self.odometry.ground_map(images, ego2img)], 1), feats

    def forward(
        self, images: Tensor, ego2img: Tensor, prev_bev: Tensor | None, has_prev: Tensor | None
    ) -> dict:
        """images uint8 [B, 6, 3, H, W]; ego2img [B, 6, 4, 4]; prev_bev [B, *state_shape] with
        has_prev [B] (1 = use it), or None. Returns bev [B, C, nx, ny], bev_state, bev_tokens
        [B, nx*ny, C], bev_pos (same shape), agent_tokens [B, Qa, C], map_tokens [B, Qm, C], the
        perception heads (see ``Planner.forward``) and, with odometry, motion (ego_motion [B, 2],
        its correlation profile)."""
        cfg = self.cfg
        b = images.shape[0]
        d = cfg.dim
        bev_state, feats = self._lift(images, ego2img)  # [B, *state_shape], [B*6, C, H/8, W/8]
        bev = bev_state[:, :d]  # [B, C, nx, ny]
        if self.temporal is not None:
            if prev_bev is None:
                prev_bev, has_prev = torch.zeros_like(bev_state), torch.zeros(b, device=bev.device)
            keep = has_prev.float().view(b, 1, 1, 1)
            bev = self.temporal(
                torch.cat([bev, prev_bev[:, :d] * keep, keep.expand(-1, 1, *bev.shape[-2:])], 1)
            )
        bev = self.bev_encoder(bev)
        bev_tokens = bev.flatten(2).transpose(1, 2)  # [B, nx*ny, C]
        bev_pos = self.lift.pos.flatten(1).t().unsqueeze(0).expand(b, -1, -1)

        heat = self.bev_agent_head(bev)  # [B, 6, nx, ny]
        seeds, ref = None, None
        if self.seeds is not None:
            *seeds, ref = self.seeds(heat, bev_tokens, bev_pos)
        agent_tokens = self.agents(bev_tokens, bev_pos, seeds)  # [B, Qa, C]
        map_tokens = self.maps(bev_tokens, bev_pos)  # [B, Qm, C]
        aux = []
        if self.refine is not None:
            q_pos = seeds[1] if seeds is not None else self.agents.pos.expand(b, -1, -1)
            centre_of = lambda t: self.centres(self.agent_box(t)[..., :2], ref)  # noqa: E731
            views = (feats, ego2img, tuple(images.shape[-2:]))
            stages = self.refine(agent_tokens, q_pos, bev_tokens, bev_pos, centre_of, views)
            aux = [self.agent_heads(t, ref) for t in [agent_tokens, *stages[:-1]]] if self.training else []
            agent_tokens = stages[-1]
        agents = self.agent_heads(agent_tokens, ref, bev)
        agent_tokens = agents.pop("tokens")
        scale = bev.new_tensor([RANGE_X, RANGE_Y])
        motion = {}
        if self.odometry is not None:
            motion = self.odometry(bev_state[:, d:], prev_bev[:, d:], has_prev)
        return {
            "bev": bev,
            "bev_state": bev_state,
            "bev_tokens": bev_tokens,
            "agent_tokens": agent_tokens,
            "map_tokens": map_tokens,
            "has_prev": has_prev,
            "motion": motion,
            **agents,
            **({"aux_agents": aux} if aux else {}),  # training with refinement: every layer's heads
            "map_logits": self.map_cls(map_tokens),
            "map_points": torch.tanh(self.map_pts(map_tokens)).reshape(b, -1, cfg.map_points, 2) * scale,
            "bev_agent_logits": heat,
            "bev_map_logits": self.bev_map_head(bev),
        }


def per_command(offsets: Tensor, command: Tensor, modes: int, waypoints: int) -> dict[str, Tensor]:
    """A planning head's output [B, modes * waypoints * 2] (waypoint offsets) -> trajectories
    [B, modes, waypoints, 2] (their cumulative sums) and the commanded one [B, waypoints, 2]."""
    b = offsets.shape[0]
    trajectories = offsets.reshape(b, modes, waypoints, 2).cumsum(2)
    pick = command.long().view(b, 1, 1, 1).expand(-1, 1, waypoints, 2)
    return {"trajectories": trajectories, "trajectory": trajectories.gather(1, pick).squeeze(1)}


class PlanningHead(nn.Module):
    """The ego query over the agent and map tokens (planning transformer) -> E and ``p_vis`` ->
    one trajectory per command."""

    def __init__(self, cfg: PlannerConfig, map_pos: nn.Parameter, cue_size: int = 0):
        super().__init__()
        self.cfg = cfg
        d = cfg.dim
        self.map_pos = [map_pos]  # the map queries' positions, the encoder's parameter (not registered twice)
        # the motion (arc length m / 5, yaw change rad * 10), its correlation profile, has_prev
        self.motion_embed = mlp(cue_size + 1, d) if cue_size else None
        self.box_pos = mlp(2, d)  # where an agent is, as a positional embedding for the planner
        self.ego_query = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.ego_status = mlp(3, d) if cfg.use_ego_status else None
        self.plan_layers = nn.ModuleList(DecoderLayer(d, cfg.heads) for _ in range(cfg.planner_layers))
        self.plan_head = mlp(d, cfg.modes * cfg.waypoints * 2, 2 * d)

    def plan_from(self, p_vis: Tensor, command: Tensor) -> dict[str, Tensor]:
        """p_vis [B, C] -> trajectories [B, 3, 6, 2] and the commanded trajectory [B, 6, 2]."""
        return per_command(self.plan_head(p_vis), command, self.cfg.modes, self.cfg.waypoints)

    def forward(self, enc: dict, command: Tensor, ego_status: Tensor | None = None) -> dict[str, Tensor]:
        """enc: ``SceneEncoder``'s outputs; command int64 [B]; ego_status [B, 3] (if the config
        uses it). Returns ego_tokens [B, 1, C], p_vis [B, C], trajectories, trajectory."""
        agent_tokens, map_tokens = enc["agent_tokens"], enc["map_tokens"]
        b = agent_tokens.shape[0]
        scale = agent_tokens.new_tensor([RANGE_X, RANGE_Y])
        ego = self.ego_query.expand(b, -1, -1)
        if self.ego_status is not None:
            ego = ego + self.ego_status(ego_status).unsqueeze(1)
        seen = None
        if self.motion_embed is not None:
            motion, has_prev = enc["motion"], enc["has_prev"]
            scale_m = agent_tokens.new_tensor([0.2, 10.0])
            cue = [motion["motion"] * scale_m, motion["profile"], has_prev.float()[:, None]]
            seen = self.motion_embed(torch.cat(cue, 1)).unsqueeze(1)  # cue [B, 2 + S + T + 1] -> [B, 1, C]
            ego = ego + seen
        scene = torch.cat([agent_tokens, map_tokens], 1)  # the ego attends agents and map
        centers = enc["agent_boxes"][..., :2]
        scene_pos = torch.cat(
            [self.box_pos(centers / scale), self.map_pos[0].unsqueeze(0).expand(b, -1, -1)], 1
        )
        zero = torch.zeros_like(ego)
        for layer in self.plan_layers:
            ego = layer(ego, zero, scene, scene_pos)
        # the motion again beside the head's input, where VAD feeds its planning head the ego status
        p_vis = (ego if seen is None else ego + seen)[:, 0]  # [B, C]: what DiMA distils into
        return {"ego_tokens": ego, "p_vis": p_vis} | self.plan_from(p_vis, command)


class Planner(nn.Module):
    """``SceneEncoder`` then ``PlanningHead``: one frame in, the plan, the BEAM tokens and every head out."""

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = SceneEncoder(cfg)
        cue = self.encoder.odometry.cue_size if cfg.odometry else 0
        self.head = PlanningHead(cfg, self.encoder.maps.pos, cue)
        self._register_load_state_dict_pre_hook(self._upgrade)

    @staticmethod
    def _upgrade(state, prefix, *args) -> None:
        new = upgrade_state_dict(state, prefix)
        state.clear()
        state.update(new)

    @property
    def odometry(self) -> GroundOdometry | None:
        return self.encoder.odometry

    @property
    def state_shape(self) -> tuple[int, int, int]:
        return self.encoder.state_shape

    def lift_bev(self, images: Tensor, ego2img: Tensor) -> Tensor:
        return self.encoder.lift_bev(images, ego2img)

    def forward(
        self,
        images: Tensor,
        ego2img: Tensor,
        command: Tensor,
        ego_status: Tensor | None = None,
        prev_bev: Tensor | None = None,
        has_prev: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """Plan one frame per batch element.

        images uint8 [B, 6, 3, H, W]; ego2img float [B, 6, 4, 4]; command int64 [B] (0 right,
        1 left, 2 straight); ego_status float [B, 3] (speed, accel, yaw rate; only if the config
        uses it); prev_bev float [B, *state_shape] (the previous frame's ``bev_state``) with
        has_prev float [B] (1 = use it).

        Returns: trajectory [B, 6, 2] (the commanded mode), trajectories [B, 3, 6, 2], p_vis [B, C]
        (penultimate planning features), the BEAM tokens bev_tokens [B, nx*ny, C], ego_tokens
        [B, 1, C], agent_tokens [B, Qa, C], map_tokens [B, Qm, C]; bev [B, C, nx, ny] (encoded);
        bev_state [B, *state_shape] (the next frame's prev_bev); with odometry ego_motion [B, 2]
        (arc length m and yaw change rad since the previous frame); agent_logits [B, Qa, 6],
        agent_boxes [B, Qa, 8], agent_vel [B, Qa, 2], agent_future [B, Qa, 6, 2] (absolute, ego
        frame); map_logits [B, Qm, 3], map_points [B, Qm, P, 2]; bev_agent_logits [B, 6, nx, ny],
        bev_map_logits [B, 3, nx, ny].
        """
        enc = self.encoder(images, ego2img, prev_bev, has_prev)
        plan = self.head(enc, command, ego_status)
        motion = enc.pop("motion")
        enc.pop("has_prev")
        out = {"ego_motion": motion["motion"]} if motion else {}
        return out | plan | enc
