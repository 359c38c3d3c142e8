"""Piecewise-polynomial trajectories, sampled anywhere from their collocation polynomials.

A reference computed by direct collocation is a polynomial per finite element, given by its values at the
element's nodes (Lagrange form). The MPC samples it at arbitrary times; the figures and the run files
sample it densely. One representation serves them all.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rlcr.core.userfiles import RunFileError


@dataclass(frozen=True, eq=False)
class PiecewisePolynomial:
    """Values of shape (n_elements, n_nodes, dim) at local nodes in [0, 1] of elements
    [breaks[k], breaks[k+1]].

    Times before the first break or after the last are clamped to the ends.
    """

    breaks: np.ndarray
    nodes: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        breaks = np.asarray(self.breaks, dtype=float)
        nodes = np.asarray(self.nodes, dtype=float)
        values = np.asarray(self.values, dtype=float)
        if breaks.ndim != 1 or len(breaks) < 2 or np.any(np.diff(breaks) <= 0):
            raise ValueError("breaks must be a strictly increasing 1-D array of at least two times")
        if nodes.ndim != 1 or len(np.unique(nodes)) != len(nodes) or nodes.min() < 0 or nodes.max() > 1:
            raise ValueError("nodes must be distinct local times in [0, 1]")
        if values.shape[:2] != (len(breaks) - 1, len(nodes)) or values.ndim != 3:
            raise ValueError(f"values must have shape ({len(breaks) - 1}, {len(nodes)}, dim); got "
                             f"{values.shape}")
        object.__setattr__(self, "breaks", breaks)
        object.__setattr__(self, "nodes", nodes)
        object.__setattr__(self, "values", values)
        # barycentric weights of the Lagrange basis on the nodes
        diff = nodes[:, None] - nodes[None, :]
        np.fill_diagonal(diff, 1.0)
        object.__setattr__(self, "_weights", 1.0 / diff.prod(axis=1))

    @property
    def start(self) -> float:
        return float(self.breaks[0])

    @property
    def end(self) -> float:
        return float(self.breaks[-1])

    @property
    def dim(self) -> int:
        return self.values.shape[2]

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """Values at times t: shape (dim,) for a scalar, (len(t), dim) for an array."""
        t_arr = np.atleast_1d(np.asarray(t, dtype=float))
        t_arr = np.clip(t_arr, self.breaks[0], self.breaks[-1])
        k = np.clip(np.searchsorted(self.breaks, t_arr, side="right") - 1, 0, len(self.breaks) - 2)
        s = (t_arr - self.breaks[k]) / (self.breaks[k + 1] - self.breaks[k])
        basis = _lagrange_basis(self.nodes, self._weights, s)  # (m, n_nodes)
        out = np.einsum("mj,mjd->md", basis, self.values[k])
        return out[0] if np.ndim(t) == 0 else out

    @classmethod
    def linear(cls, times: np.ndarray, samples: np.ndarray) -> PiecewisePolynomial:
        """The piecewise-linear interpolant of samples (len(times), dim)."""
        samples = np.asarray(samples, dtype=float)
        return cls(np.asarray(times, dtype=float), np.array([0.0, 1.0]),
                   np.stack([samples[:-1], samples[1:]], axis=1))


def _lagrange_basis(nodes: np.ndarray, weights: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Lagrange basis values (len(s), len(nodes)) by the barycentric formula; exact at the nodes."""
    diff = s[:, None] - nodes[None, :]
    exact = np.abs(diff) <= 1e-14
    hit = exact.any(axis=1)
    basis = exact.astype(float)
    off = ~hit
    terms = weights[None, :] / diff[off]
    basis[off] = terms / terms.sum(axis=1, keepdims=True)
    return basis


@dataclass(frozen=True, eq=False)
class Reference:
    """A vehicle's reference trajectory: states (x, y, psi, v, delta) and inputs (a, omega) over
    [0, duration].

    `states` and `inputs` are piecewise polynomials; after the end the reference holds its final state.
    Headings are continuous along the trajectory (not wrapped), so psi can be compared with a wrapped
    heading only modulo 2 pi.
    """

    vehicle_id: str
    states: PiecewisePolynomial
    inputs: PiecewisePolynomial
    step_times: np.ndarray  # times of the strategy steps, where the strategy-guided sets bind

    @property
    def duration(self) -> float:
        return self.states.end

    def sample(self, times: np.ndarray) -> np.ndarray:
        """States at the given times, shape (len(times), 5)."""
        return self.states(np.asarray(times, dtype=float))

    def sample_inputs(self, times: np.ndarray) -> np.ndarray:
        """Inputs at the given times, shape (len(times), 2)."""
        return self.inputs(np.asarray(times, dtype=float))

    def from_time(self, start: float) -> Reference:
        """The same trajectory with its clock set back by `start`: time 0 of the result is `start` here (after
        the end, the final state held)."""
        def shifted(p: PiecewisePolynomial) -> PiecewisePolynomial:
            return PiecewisePolynomial(p.breaks - start, p.nodes, p.values)

        return Reference(self.vehicle_id, shifted(self.states), shifted(self.inputs), self.step_times - start)


MAX_RUN_MAGNITUDE = 1e6
"""Largest magnitude of a time (s), state or input component in trajectories.npz: a lot is tens of metres and
a run minutes long, so larger values are a corrupt file (and would overflow the geometry of the audit)."""


@dataclass(frozen=True)
class Trajectories:
    t: np.ndarray  # (T,)
    states: np.ndarray  # (V, T, 5)
    inputs: np.ndarray  # (V, T, 2)
    vehicles: tuple[str, ...]
    control_period: float
    contacts: dict[tuple[str, str], int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        problems = trajectory_problems(self)
        if problems:
            raise RunFileError("trajectories: " + "; ".join(problems))


def trajectory_problems(tr: Trajectories) -> list[str]:
    t, states, inputs = np.asarray(tr.t), np.asarray(tr.states), np.asarray(tr.inputs)
    problems = [f"{name} must be real numbers, got {values.dtype}" for name, values in
                (("t", t), ("states", states), ("inputs", inputs)) if values.dtype.kind not in "iuf"]
    if problems:
        return problems
    if t.ndim != 1 or t.size < 2:
        problems.append(f"t must have shape (T,) with T >= 2, got {t.shape}")
    elif not np.all(np.diff(t) > 0):
        problems.append("t must be strictly increasing")
    V, T = len(tr.vehicles), t.shape[0] if t.ndim == 1 else -1
    if states.shape != (V, T, 5):
        problems.append(f"states must have shape (V, T, 5) = ({V}, {T}, 5), got {states.shape}")
    if inputs.shape != (V, T, 2):
        problems.append(f"inputs must have shape (V, T, 2) = ({V}, {T}, 2), got {inputs.shape}")
    if V == 0:
        problems.append("there must be at least one vehicle")
    if len(set(tr.vehicles)) != V:
        problems.append(f"vehicle ids must be unique, got {list(tr.vehicles)}")
    for name, values in (("t", t), ("states", states), ("inputs", inputs)):
        if not np.isfinite(values).all():
            problems.append(f"{name} must be finite")
        elif values.size and np.abs(values).max() > MAX_RUN_MAGNITUDE:
            problems.append(f"{name} must lie within +-{MAX_RUN_MAGNITUDE:g}")
    if not (np.isfinite(tr.control_period) and tr.control_period > 0):
        problems.append(f"control_period must be > 0, got {tr.control_period}")
    return problems


def interpolate_states(t: np.ndarray, states: np.ndarray, times: np.ndarray) -> np.ndarray:
    """States (V, T, n) sampled at t, linearly interpolated at `times` (clamped to [t0, tT]); the heading
    (column 2) is interpolated along the shorter way round. Returns (V, len(times), n)."""
    unwrapped = np.array(states, dtype=float)
    unwrapped[..., 2] = np.unwrap(unwrapped[..., 2], axis=1)
    return np.stack([np.stack([np.interp(times, t, unwrapped[v, :, j])
                               for j in range(unwrapped.shape[2])], -1)
                     for v in range(unwrapped.shape[0])])
