"""The search plane of one ES iteration: what the dashboard's plane panel draws and ``log.jsonl`` records.

The plane is spanned by e1, the unit descent direction of the newest surrogate (−∇̂f_drs), and e2, the unit
part of the ES descent estimate (−g) orthogonal to e1; it is the plane in which the surrogate and the
estimate can be compared at a glance. Vanilla-ES has no surrogate: e1 is then −g's direction and e2 the
part of the step orthogonal to it. Projected onto the plane (all in θ units, the unit vectors' coordinates
u along e1 and v along e2):

- ``samples``: the 2P perturbations ±ε_i, in the order of the candidates (θ+ε_1..θ+ε_P, θ−ε_1..θ−ε_P);
- ``axes``: the standard deviations of the sampling distribution along e1 and e2, and ``correlation``
  between them (0 when e1 lies in the guiding subspace, as it does right after the surrogate was added);
  for Guided-ES ε ~ N(0, σ²Σ) with Σ = (α/n)·I + ((1−α)/k')·UUᵀ, so a small α stretches the ellipse along
  e1 (σ²(α/n + (1−α)/k')) and shrinks it across (σ²α/n when e2 ⊥ U);
- ``step``: θ_after − θ_before, as taken (Fromage normalises per layer, so it need not lie in the plane:
  ``step_in_plane`` is the fraction of its length that does);
- ``surrogate`` and ``estimate``: their descent directions drawn at the step's length (at the e1 axis when
  the step is zero), since a gradient is not in θ units; ``norms`` keeps their true lengths;
- ``angles``: in degrees, between the surrogate, the estimate and the step, in the full space;
- ``split``: the expected ‖ε‖² in the full space and in the surrogate subspace: [σ²α, σ²(1−α)] for
  Guided-ES, [nσ², 0] for Vanilla-ES.

NumPy on arrays the trainer already has (the basis through Guided-ES's own jitted ``orthonormal_basis``);
the (2P, n) candidates stay in float32, as trained: ε_i = (c_i − c_{i+P})/2 is exact to float32's rounding
of the result either way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from optimizers.guided_es import GuidedES, orthonormal_basis
from optimizers.surrogates import host_cosine
from optimizers.vanilla_es import VanillaES

TINY = 1e-12  # relative length under which a direction is taken to be absent
_basis = jax.jit(orthonormal_basis)  # one compiled call per iteration instead of NumPy's QR and SVD


@dataclass(frozen=True)
class Sampling:
    """ε = full_std·z + subspace_std·Uᵀz' with z ~ N(0, I_n), z' ~ N(0, I_k') and ``basis`` U's rows."""

    full_std: float
    subspace_std: float
    basis: np.ndarray  # (k', n), orthonormal rows; (0, n) without a subspace

    def covariance(self, first: np.ndarray, second: np.ndarray) -> float:
        """Cov(ε·first, ε·second) for unit vectors ``first`` and ``second``."""
        along = float(first @ second) * self.full_std**2
        if len(self.basis):
            along += float((self.basis @ first) @ (self.basis @ second)) * self.subspace_std**2
        return along

    def split(self) -> list[float]:
        """E‖ε‖² from the full-space term and from the subspace term."""
        n = self.basis.shape[1]
        return [n * self.full_std**2, len(self.basis) * self.subspace_std**2]


def guided_sampling(sigma: float, alpha: float, history: np.ndarray, rank: int) -> Sampling:
    """The distribution Guided-ES sampled from: the basis of ``history`` as Guided-ES itself builds it
    (``orthonormal_basis``: unit rows, singular values above ``RANK_RTOL`` of the largest), k' = ``rank``
    (0: full space)."""
    n = np.shape(history)[1]
    basis = np.zeros((0, n))
    if rank > 0:
        rows, kept = _basis(jnp.asarray(history))
        basis = np.asarray(rows, np.float64)[np.asarray(kept)][:rank]
    alpha = alpha if len(basis) else 1.0
    subspace_std = sigma * math.sqrt((1 - alpha) / len(basis)) if len(basis) else 0.0
    return Sampling(sigma * math.sqrt(alpha / n), subspace_std, basis)


def isotropic_sampling(sigma: float, n: int) -> Sampling:
    """Vanilla-ES: σ per coordinate."""
    return Sampling(sigma, 0.0, np.zeros((0, n)))


def search_plane(
    perturbations: np.ndarray,
    estimate: np.ndarray,
    step: np.ndarray,
    sampling: Sampling,
    surrogate_gradient: np.ndarray | None = None,
) -> dict | None:
    """The plane record (module docstring) from the (P, n) perturbations ε_i, the ES estimate g and the
    step (both (n,)), the sampling distribution and the surrogate as an uphill gradient (None without one).
    None when no direction spans a plane (no usable surrogate and a zero estimate)."""
    perturbations = np.asarray(perturbations)
    estimate, step = (np.asarray(a, np.float64) for a in (estimate, step))
    surrogate = _usable(surrogate_gradient)
    descent = _unit(-estimate)
    first = _unit(-surrogate) if surrogate is not None else descent
    if first is None:
        return None
    others = [-estimate, step, *perturbations] if surrogate is not None else [step, *perturbations]
    second = _unit_orthogonal(first, others)
    frame = np.stack([first, second if second is not None else np.zeros_like(first)])
    variances = [sampling.covariance(row, row) for row in frame]
    axes = [math.sqrt(max(variance, 0.0)) for variance in variances]
    arrow_length = float(np.linalg.norm(step)) or axes[0]
    projected = perturbations @ frame.T
    return {
        "axes": axes,
        "correlation": sampling.covariance(*frame) / (axes[0] * axes[1]) if axes[0] * axes[1] > 0 else 0.0,
        "samples": _rounded(np.concatenate([projected, -projected])),
        "surrogate": _rounded(frame @ first * arrow_length) if surrogate is not None else None,
        "estimate": _rounded(frame @ descent * arrow_length) if descent is not None else [0.0, 0.0],
        "step": _rounded(frame @ step),
        "step_in_plane": _in_plane(frame, step),
        "norms": {
            "surrogate": float(np.linalg.norm(surrogate)) if surrogate is not None else None,
            "estimate": float(np.linalg.norm(estimate)),
            "step": float(np.linalg.norm(step)),
        },
        "angles": {
            "surrogate_estimate": _angle(-surrogate, -estimate) if surrogate is not None else None,
            "estimate_step": _angle(-estimate, step),
            "surrogate_step": _angle(-surrogate, step) if surrogate is not None else None,
        },
        "split": sampling.split(),
    }


def iteration_plane(
    strategy: object,
    state: object,
    theta_before: np.ndarray,
    candidates: np.ndarray,
    surrogate_gradient: np.ndarray | None,
) -> dict | None:
    """The plane of an iteration of Guided-ES or Vanilla-ES (None for the others): ``state`` after
    ``tell``, ``candidates`` as ``ask`` returned them, ``surrogate_gradient`` the uphill surrogate."""
    if not isinstance(strategy, GuidedES | VanillaES):
        return None
    candidates = np.asarray(candidates)
    pairs = len(candidates) // 2
    perturbations = (candidates[:pairs] - candidates[pairs:]) / 2
    sigma = strategy.hyper.sigma
    if isinstance(strategy, GuidedES):
        rank = int(state.subspace_rank)
        sampling = guided_sampling(sigma, float(state.alpha), state.surrogate_history, rank)
        surrogate = surrogate_gradient if bool(state.surrogate_valid) and rank > 0 else None
    else:
        sampling, surrogate = isotropic_sampling(sigma, candidates.shape[1]), None
    step = np.asarray(state.mean, np.float64) - np.asarray(theta_before, np.float64)
    return search_plane(perturbations, np.asarray(state.last_estimate), step, sampling, surrogate)


def _usable(vector: np.ndarray | None) -> np.ndarray | None:
    if vector is None:
        return None
    vector = np.asarray(vector, np.float64)
    return vector if np.all(np.isfinite(vector)) and np.any(vector != 0) else None


def _unit(vector: np.ndarray) -> np.ndarray | None:
    norm = float(np.linalg.norm(vector))
    return vector / norm if norm > 0 and math.isfinite(norm) else None


def _unit_orthogonal(first: np.ndarray, candidates: list[np.ndarray]) -> np.ndarray | None:
    """The unit part orthogonal to ``first`` of the first candidate that has one."""
    for candidate in candidates:
        scale = float(np.linalg.norm(candidate))
        if scale == 0 or not math.isfinite(scale):
            continue
        rest = candidate - (candidate @ first) * first
        if np.linalg.norm(rest) > TINY * scale:
            return rest / np.linalg.norm(rest)
    return None


def _in_plane(frame: np.ndarray, vector: np.ndarray) -> float | None:
    norm = float(np.linalg.norm(vector))
    return float(np.linalg.norm(frame @ vector)) / norm if norm > 0 else None


def _angle(first: np.ndarray, second: np.ndarray) -> float | None:
    cosine = host_cosine(first, second)  # NaN where a length is zero or not finite
    if math.isnan(cosine):
        return None
    return math.degrees(math.acos(max(-1.0, min(1.0, cosine))))


def _rounded(values: np.ndarray) -> list:
    """JSON-ready, at float32 precision (what θ is trained in)."""
    return np.asarray(values, np.float32).astype(float).tolist()
