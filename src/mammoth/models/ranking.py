"""Which of the sampled candidate trajectories a policy drives (``model.ranking``).

* ``cost`` (the paper, Sec. III-D): the lowest mean predicted traversability cost; needs the heuristic.
* ``first``: sample 0, a random draw (the paper's rows without the heuristic, as NoMaD does).
* ``consensus``: the candidate nearest the candidates' mean (squared distance summed over the waypoints): a
  real sample, but the one closest to the conditional mean. Why: on the cpu recipe the samples' mean
  follows held-out turns (r 0.25 after a head stage) while the cheapest sample does not (0.095), because the
  predicted cost does not tell a turn from driving straight (report/cpu/left_run).

One function serves the eager policy, the Navigator's compiled sampler and the ONNX graph, so the three
cannot choose differently.
"""

from __future__ import annotations

import torch

#: the values ``model.ranking`` accepts
RANKINGS = ("cost", "first", "consensus")


def check_ranking(ranking: str, heuristic: bool) -> None:
    """A clear error for an unknown ranking, or ``cost`` without a cost to rank by."""
    if ranking not in RANKINGS:
        raise ValueError(f"model.ranking={ranking!r}; allowed {list(RANKINGS)}")
    if ranking == "cost" and not heuristic:
        raise ValueError("model.ranking=cost needs the traversability heuristic: set heuristic=on or model.ranking=first")


def variant_name(experiment: str, ranking: str) -> str:
    """The results row (folder) of ``experiment``'s checkpoint driven with another ``ranking``."""
    return f"{experiment}@{ranking}"


def choose(ranking: str, waypoints: torch.Tensor, costs: torch.Tensor | None) -> torch.Tensor:
    """Index ``[B]`` of the chosen candidate among ``waypoints [B, N, T, 2]`` (``costs [B, N, T]`` or None).
    ``cost`` without costs falls back to sample 0."""
    if ranking == "cost" and costs is not None:
        return costs.mean(-1).argmin(-1)
    if ranking == "consensus":
        centre = waypoints.mean(1, keepdim=True)
        return ((waypoints - centre) ** 2).sum((-1, -2)).argmin(-1)
    return torch.zeros(waypoints.shape[0], dtype=torch.long, device=waypoints.device)


def pick(ranking: str, waypoints: torch.Tensor, costs: torch.Tensor | None) -> torch.Tensor:
    """The candidates ``[B, T, 2]`` that ``ranking`` chooses among ``waypoints [B, N, T, 2]`` (:func:`choose`)."""
    index = choose(ranking, waypoints, costs)
    return waypoints[torch.arange(waypoints.shape[0], device=waypoints.device), index]
