"""How the models of a bank connect: the synthesized paths' records and the portals they open
(Sec. 4.3, NOTES.md "Diffusion and moving between models", "map the particle into n").

A portal is (model m, sample s) -> (model n, sample t): a particle whose nearest training
sample in m is s may be moved to the latent point X_n[t] of n. For a path between i and j
(model i holds its synthesized samples, ``path_portals``):

- forward, in model i: every synthesized sample -> the path's end frame in j (a real sample
  of j, so its latent point in j is the exact correspondent of the path's end pose);
- reverse, in model j (whose files must not change, so this lives in the manifest): j's end
  frame of the path -> the synthesized sample of the path *adjacent to* that end frame (the
  nearest path pose to it: the first synthesized row for a path leaving j, the last for one
  arriving in j);
- a path with n_synth = 0 links its two real end frames in both directions.

When one sample has several portals (a frame of j that ends paths of several later models),
the per-sample arrays (``portal_arrays``) keep the first in bank order (the earliest path);
the complete list stays in ``ModelBank.portals``. The tracker's rule generalizes to "nearest
sample has a portal (``portal_target_model >= 0``)".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.sparse import coo_array
from scipy.sparse.csgraph import connected_components

__all__ = ["PathRecord", "Portal", "path_portals", "portal_arrays", "portal_groups"]


@dataclass(frozen=True)
class PathRecord:
    """Where one synthesized transition path of an independent bank lives.

    Attributes
    ----------
    id : int
        Index of the path in ``ModelBank.paths`` (``ActionModel.sample_path``).
    source, target : str
        Action names: the path runs from frame ``i`` of ``source`` to frame ``j`` of ``target``.
    i, j : int
    n_synth : int
        Its synthesized rows, the model's samples ``samples[0] .. samples[1] - 1``.
    model : int
        The model holding its samples (the later action, i of L2).
    other_model : int
        The earlier model at its other end (j < i).
    samples : (start, stop)
        Its rows in ``model``: [start, stop), stop - start = max(n_synth, 0).
    end_in_model, end_in_other : int
        Its end frames in the two models' actions.
    """

    id: int
    source: str
    target: str
    i: int
    j: int
    n_synth: int
    model: int
    other_model: int
    samples: tuple[int, int]
    end_in_model: int
    end_in_other: int

    def to_dict(self) -> dict[str, Any]:
        """Plain values, in the bank manifest's keys (``from``, ``to``, ...)."""
        return {
            "id": self.id,
            "from": self.source,
            "to": self.target,
            "i": self.i,
            "j": self.j,
            "n_synth": self.n_synth,
            "model": self.model,
            "other_model": self.other_model,
            "samples": list(self.samples),
            "end_in_model": self.end_in_model,
            "end_in_other": self.end_in_other,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PathRecord:
        """From ``to_dict``; KeyError / ValueError / TypeError for a malformed record."""
        start, stop = (int(v) for v in d["samples"])
        return cls(
            id=int(d["id"]), source=str(d["from"]), target=str(d["to"]), i=int(d["i"]),
            j=int(d["j"]), n_synth=int(d["n_synth"]), model=int(d["model"]),
            other_model=int(d["other_model"]), samples=(start, stop),
            end_in_model=int(d["end_in_model"]), end_in_other=int(d["end_in_other"]),
        )


@dataclass(frozen=True)
class Portal:
    """(model, sample) -> (target_model, target_sample), opened by path ``path``."""

    model: int
    sample: int
    target_model: int
    target_sample: int
    path: int

    def to_dict(self) -> dict[str, int]:
        return {"model": self.model, "sample": self.sample, "target_model": self.target_model,
                "target_sample": self.target_sample, "path": self.path}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Portal:
        return cls(int(d["model"]), int(d["sample"]), int(d["target_model"]),
                   int(d["target_sample"]), int(d["path"]))


def path_portals(rec: PathRecord, other_name: str) -> list[Portal]:
    """The portals path ``rec`` opens (module docstring), in manifest order.

    ``other_name`` is the action of ``rec.other_model``: the path leaves it when it is the
    path's source.
    """
    i, j, pid = rec.model, rec.other_model, rec.id
    if rec.n_synth <= 0:  # adjacent end frames: link the two real samples both ways
        return [Portal(i, rec.end_in_model, j, rec.end_in_other, pid),
                Portal(j, rec.end_in_other, i, rec.end_in_model, pid)]
    start, stop = rec.samples
    forward = [Portal(i, s, j, rec.end_in_other, pid) for s in range(start, stop)]
    adjacent = start if rec.source == other_name else stop - 1
    return forward + [Portal(j, rec.end_in_other, i, adjacent, pid)]


def portal_arrays(latents: Sequence[np.ndarray],
                  portals: Sequence[Portal]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per model, the (N,) target model and (N, d) target latent point of every sample.

    ``latents[m]`` is model m's (N_m, d) training latents. -1 and NaN where a sample has no
    portal; the first portal of a sample wins. ValueError for a portal naming a model or a
    sample the bank does not have.
    """
    out = [(np.full(len(x), -1, dtype=np.int64), np.full(x.shape, np.nan)) for x in latents]
    for p in portals:
        if not (0 <= p.model < len(latents) and 0 <= p.target_model < len(latents)):
            raise ValueError(f"portal {p.to_dict()} names a model the bank does not have")
        if not (0 <= p.sample < len(latents[p.model])
                and 0 <= p.target_sample < len(latents[p.target_model])):
            raise ValueError(f"portal {p.to_dict()} names a sample out of range")
        model, latent = out[p.model]
        if model[p.sample] >= 0:
            continue
        model[p.sample] = p.target_model
        latent[p.sample] = latents[p.target_model][p.target_sample]
    return out


def portal_groups(n_models: int, portals: Sequence[Portal]) -> list[list[int]]:
    """The groups of models that portal moves join: strongly connected components of the
    directed graph m -> n of the portals, each sorted, in the order of their first model.

    One group holds every model when a particle can travel through portals from any model
    to any other, as M4 (all its particles in one model) must to switch action; a model alone
    in its group can be reached (or left) only by a re-spread.
    """
    if n_models <= 0:
        return []
    src = np.array([p.model for p in portals], dtype=np.int64)
    dst = np.array([p.target_model for p in portals], dtype=np.int64)
    graph = coo_array((np.ones(len(src)), (src, dst)), shape=(n_models, n_models))
    _, label = connected_components(graph, directed=True, connection="strong")
    groups: dict[int, list[int]] = {}
    for m, g in enumerate(label):
        groups.setdefault(int(g), []).append(m)
    return sorted(groups.values(), key=lambda g: g[0])
