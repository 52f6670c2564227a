"""From evaluation samples to the agents a model runs on.

lstm / o-lstm / s-lstm: one agent per pedestrian sample.
sg-lstm: one agent per entity: the pedestrians of a window that share a group
label and are linked within 2.5 m at the last observed step
(`edge.predict.predictor.form_entities`), or a pedestrian alone. Members of a
*detected* group must also move together at that step (velocities within
`group_link_dv_mps`, set per protocol by `training.predictors.train.SG_LINK_DV_MPS`): the group-as-one-entity assumption
only holds for them, and detected labels are noisier than annotated ones.
Annotated labels (groups.txt) are linked by distance alone. The entity's track
is the centroid of its members; each member is predicted as the entity's
predicted trajectory plus the member's offset from the centroid at the last
observed step, and is scored against its own ground truth.

Group labels come from groups.txt where the scene's ids allow it
(`WindowSet.has_groups`), otherwise from the online trajectory group detector
run on the observed window only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.grouping.linking import DEFAULT_LINK_M
from edge.grouping.online import detect_window_labels  # NumPy-only online detector
from edge.predict.predictor import form_entities  # the edge runtime's own entity formation, shared
from training.data.protocols import WindowSet


@dataclass(frozen=True)
class Agents:
    """Agents of a set of windows, plus how samples map onto them."""

    obs_m: np.ndarray  # (n_agents, obs_len, 2) world positions (centroid for a group)
    scene: np.ndarray  # (n_agents,) window index: agents of one window see each other
    sample_agent: np.ndarray  # (n_samples,) agent of each sample
    sample_offset_m: np.ndarray  # (n_samples, 2) member minus centroid at the last observed step
    n_members: np.ndarray  # (n_agents,) members per agent


def label_source(ws: WindowSet) -> dict[str, str]:
    """Which group source each file of the set uses (reported by `sgnav eval`)."""
    pairs = zip(ws.tables, ws.has_groups, strict=True)
    return {name: ("groups.txt" if has else "trajectory detector") for name, has in pairs}


def window_labels(ws: WindowSet) -> np.ndarray:
    """(n_samples,) group label per sample, unique over the set; -1 = no group."""
    labels = ws.group.copy()
    need = [w for w in range(ws.n_windows) if not ws.has_groups[ws.window_table[w]]]
    if need:
        next_label = int(labels.max()) + 1 if labels.size else 0
        for w in need:
            sl = slice(int(ws.window_start[w]), int(ws.window_start[w + 1]))
            det = detect_window_labels(ws.obs_m[sl])  # (n,) labels from the observed window only
            labels[sl] = np.where(det >= 0, det + next_label, -1)
            next_label += int(det.max()) + 1 if det.size and det.max() >= 0 else 0
    return labels


def per_pedestrian_agents(ws: WindowSet) -> Agents:
    n = ws.n_samples
    return Agents(ws.obs_m, ws.window_of_sample, np.arange(n), np.zeros((n, 2)), np.ones(n, np.int64))


def entity_agents(ws: WindowSet, labels: np.ndarray | None = None, link_m: float = DEFAULT_LINK_M,
                  link_dv_mps: float = np.inf, annotated_dv_mps: float | None = None) -> Agents:
    """Entities of each window: same label, linked within `link_m` and `link_dv_mps` at the last observed step.

    `annotated_dv_mps`, when given, replaces `link_dv_mps` for files whose labels are annotated (groups.txt).
    """
    labels = window_labels(ws) if labels is None else labels
    obs_parts, scene_parts, members_parts = [], [], []
    sample_agent = np.zeros(ws.n_samples, np.int64)
    offset = np.zeros((ws.n_samples, 2))
    n_agents = 0
    for w, sl in ws.windows():
        obs = ws.obs_m[sl]  # (n, obs_len, 2)
        annotated = ws.has_groups[ws.window_table[w]]
        dv = annotated_dv_mps if (annotated and annotated_dv_mps is not None) else link_dv_mps
        ent, centroid, member_offset = form_entities(obs, labels[sl], float(ws.window_dt_s[w]), link_m, dv)
        if centroid is None:  # nobody linked: every pedestrian is its own entity
            centroid = obs
        else:
            offset[sl] = member_offset
        n_ent = centroid.shape[0]
        obs_parts.append(centroid)
        scene_parts.append(np.full(n_ent, w))
        members_parts.append(np.bincount(ent, minlength=n_ent))
        sample_agent[sl] = ent + n_agents
        n_agents += n_ent
    obs_len = ws.protocol.obs_len
    return Agents(
        np.concatenate(obs_parts) if obs_parts else np.zeros((0, obs_len, 2)),
        np.concatenate(scene_parts).astype(np.int64) if scene_parts else np.zeros(0, np.int64),
        sample_agent,
        offset,
        np.concatenate(members_parts).astype(np.int64) if members_parts else np.zeros(0, np.int64),
    )


def build_agents(model_name: str, ws: WindowSet, config=None) -> Agents:
    """Agents for a model; SG-LSTM takes its linking limits from the model's BackboneConfig."""
    if model_name != "sg-lstm":
        return per_pedestrian_agents(ws)
    if config is None:
        return entity_agents(ws)
    return entity_agents(ws, link_m=config.group_link_m, link_dv_mps=config.group_link_dv_mps,
                         annotated_dv_mps=np.inf)
