"""Linear baselines with closed-form ``A, B, C`` on the same data: DMDc and EDMDc.

- **DMDc** (identity lifting): ``z = nu / s`` with ``s`` the per-component standard deviation
  of the training velocities (a diagonal similarity transform, which leaves predictions
  unchanged and only improves conditioning); ``[A, B] = Gbar [G; U]^+``, ``C = diag(s)``.
- **EDMDc** (fixed dictionary): ``z = [nu / s, psi(nu / s)]`` with ``psi`` either every
  monomial of degree 2..``degree`` or Gaussian radial basis functions centred on training
  points, minus their value at ``nu = 0`` (so the origin lifts to the origin and the
  equilibrium ``nu = 0, a = 0`` of a vessel without wind stays an equilibrium of the model);
  ``A, B`` by eq. (12); ``C = X G^+`` attains ``L2 = 0`` with ``[diag(s), 0]`` (the state is
  in the dictionary), which is the solution used.

Both accept ``input_delay_steps = k``: the lifted state then also carries the last ``k``
commands as an exact shift register, as in :mod:`c3d_asv.koopman.dkr` (the like-for-like
baseline of the DKR with a known input delay); only the rows of ``z_{k+1}`` that lift the
velocity are fitted by eq. (12).

Neither has a constant feature: a constant would be an uncontrollable mode at eigenvalue 1
and break the LQR's Riccati equation.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from c3d_asv.errors import C3DInputError, DegenerateDataError, ModelFileError
from c3d_asv.io import atomic_write
from c3d_asv.koopman.base import (
    MAX_INPUT_DELAY_STEPS,
    PredictorMixin,
    append_history,
    as_nu,
    assemble_shift,
    check_lifted_rank,
    check_training_data,
    closed_form_ab,
    history_rows,
)
from c3d_asv.koopman.data import TransitionSet

__all__ = ["DMDc", "EDMDc", "EDMDcParams"]

_NPZ_FORMAT = "c3d-linear-koopman-1"


def _scale_of(nu: np.ndarray) -> np.ndarray:
    s = np.std(nu, axis=0)
    return np.where(s > 1e-9, s, 1.0)


def _save_npz(path: Path, arrays: dict) -> Path:
    return atomic_write(path, lambda fh: np.savez(fh, **arrays))


class DMDc(PredictorMixin):
    """Dynamic mode decomposition with control: ``nu_{k+1} = A nu_k + B a_k``.

    Parameters
    ----------
    ridge : float
        Relative Tikhonov weight in eq. (12) (0: plain pseudo-inverse).
    affine : bool
        Fit ``nu' = A nu + B a + d`` (a row of ones appended to ``U`` in eq. (12)); the
        standard DMDc (default) has no ``d``.
    input_delay_steps : int
        Past commands carried in the lifted state (shift register; 0: standard DMDc).

    Examples
    --------
    >>> from c3d_asv.koopman.toys import LinearToy
    >>> from c3d_asv.koopman.data import collect
    >>> import numpy as np
    >>> plant = LinearToy()
    >>> data = collect(plant, np.random.default_rng(0).uniform(-1, 1, (300, 2)), seed=0)
    >>> m = DMDc().fit(data)
    >>> bool(np.allclose(m.C @ m.A @ np.linalg.inv(m.C), plant.A, atol=1e-8))
    True
    """

    name = "dmdc"

    def __init__(self, *, ridge: float = 0.0, affine: bool = False, input_delay_steps: int = 0) -> None:
        self.ridge = float(ridge)
        self.affine = bool(affine)
        if isinstance(input_delay_steps, bool) or not isinstance(input_delay_steps, int) \
                or not 0 <= input_delay_steps <= MAX_INPUT_DELAY_STEPS:
            raise C3DInputError(f"input_delay_steps must be an integer in [0, {MAX_INPUT_DELAY_STEPS}], "
                                f"got {input_delay_steps!r}")
        self.input_delay_steps = input_delay_steps
        self._A = self._B = self._C = self._d = None
        self._scale = None

    @property
    def r(self) -> int:
        """Lifted dimension (3, plus 2 per past command)."""
        return 3 + 2 * self.input_delay_steps

    def _lift_impl(self, arr: np.ndarray) -> np.ndarray:
        return arr / self._scale

    def lift(self, nu: np.ndarray) -> np.ndarray:
        """``z = g(nu)`` (``nu / s`` for DMDc); ``nu`` (3,) or (N, 3).

        Raises
        ------
        C3DInputError
            With ``input_delay_steps > 0`` (use :meth:`lift_with_history`).
        """
        self._require_fitted()
        if self.input_delay_steps:
            raise C3DInputError(f"this model carries the last {self.input_delay_steps} commands in its lifted"
                                " state; use lift_with_history(nu, past_actions)")
        arr, single = as_nu(nu)
        z = self._lift_impl(arr)
        return z[0] if single else z

    def lift_with_history(self, nu: np.ndarray, past_actions: np.ndarray) -> np.ndarray:
        """``[g(nu); a_{t-1}; ...; a_{t-k}]``; ``past_actions`` (k, 2) or (N, k, 2) in time order."""
        self._require_fitted()
        arr, single = as_nu(nu)
        g = self._lift_impl(arr)
        return append_history(g[0] if single else g, past_actions, self.input_delay_steps, lambda a: a)

    def _fit_lifted(self, data: TransitionSet, *, what: str) -> None:
        """Eq. (12) on the lifted data (with the past commands when ``input_delay_steps > 0``)."""
        k = self.input_delay_steps
        g, gn, u = self._lift_impl(data.nu), self._lift_impl(data.nu_next), data.a
        if k:
            hist = history_rows(data.segments(), len(data), k)
            rows = np.flatnonzero((hist >= 0).all(axis=1))
            if rows.size < self.r + 3:
                raise DegenerateDataError(f"{what}: only {rows.size} transitions have their {k} past commands"
                                          " in the data; too few for eq. (12)")
            g = np.hstack([g[rows], data.a[hist[rows]].reshape(rows.size, 2 * k)])
            gn, u = gn[rows], u[rows]
        check_lifted_rank(g, u, affine=self.affine, what=what)
        top = closed_form_ab(g, gn, u, ridge=self.ridge, affine=self.affine)
        self._A, self._B, self._d = assemble_shift(*top, k)

    def fit(self, data: TransitionSet) -> "DMDc":
        """Fit ``A, B`` by eq. (12) on all transitions of ``data``; returns ``self``."""
        if not isinstance(data, TransitionSet):
            raise C3DInputError(f"fit takes a TransitionSet, got {type(data).__name__}")
        check_training_data(data.nu, data.a, r=self.r)
        self._scale = _scale_of(data.nu)
        self._fit_lifted(data, what="lifted data")
        self._C = np.hstack([np.diag(self._scale), np.zeros((3, self.r - 3))])
        return self

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model atomically as ``.npz``."""
        self._require_fitted()
        return _save_npz(Path(path), {"format": np.array(_NPZ_FORMAT), "kind": np.array("dmdc"),
                                      "A": self._A, "B": self._B, "C": self._C, "d": self._d,
                                      "scale": self._scale, "ridge": np.array(self.ridge),
                                      "affine": np.array(self.affine),
                                      "input_delay_steps": np.array(self.input_delay_steps)})

    @classmethod
    def _from_arrays(cls, z: dict) -> "DMDc":
        m = cls(ridge=float(z["ridge"]), affine=bool(z["affine"]),
                input_delay_steps=int(z["input_delay_steps"]) if "input_delay_steps" in z else 0)
        m._A, m._B, m._C, m._d, m._scale = z["A"], z["B"], z["C"], z["d"], z["scale"]
        return m


@dataclass(frozen=True)
class EDMDcParams:
    """Dictionary of :class:`EDMDc`.

    Parameters
    ----------
    kind : str
        ``"poly"`` (monomials of degree 2..``degree``) or ``"rbf"`` (Gaussian bumps).
    degree : int
        Highest monomial degree for ``"poly"``.
    n_rbf : int
        Number of radial basis functions for ``"rbf"`` (centres: training points chosen with
        a seeded farthest-point pass).
    ridge : float
        Relative Tikhonov weight in eq. (12).
    seed : int
        Seed for the choice of RBF centres.
    affine : bool
        Add the constant term ``d`` to eq. (3) (see :class:`DMDc`).
    input_delay_steps : int
        Past commands carried in the lifted state (see :class:`DMDc`).
    """

    kind: str = "poly"
    degree: int = 3
    n_rbf: int = 20
    ridge: float = 1e-8
    seed: int = 0
    affine: bool = False
    input_delay_steps: int = 0

    def __post_init__(self) -> None:
        if self.kind not in ("poly", "rbf"):
            raise C3DInputError(f"EDMDcParams.kind must be 'poly' or 'rbf', got {self.kind!r}")
        if not (isinstance(self.degree, int) and 2 <= self.degree <= 6):
            raise C3DInputError(f"EDMDcParams.degree must be an integer in [2, 6], got {self.degree!r}")
        if not (isinstance(self.n_rbf, int) and 1 <= self.n_rbf <= 500):
            raise C3DInputError(f"EDMDcParams.n_rbf must be an integer in [1, 500], got {self.n_rbf!r}")
        r = self.ridge
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not (0 <= r < float("inf")):
            raise C3DInputError(f"EDMDcParams.ridge must be a finite number >= 0, got {r!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**32:
            raise C3DInputError(f"EDMDcParams.seed must be an integer in [0, 2^32), got {self.seed!r}")
        v = self.input_delay_steps
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_INPUT_DELAY_STEPS:
            raise C3DInputError(f"EDMDcParams.input_delay_steps must be an integer in [0, {MAX_INPUT_DELAY_STEPS}], "
                                f"got {v!r}")


class EDMDc(DMDc):
    """Extended DMD with control on a fixed polynomial or RBF dictionary.

    Parameters
    ----------
    params : EDMDcParams, optional
        Dictionary and regularisation.
    """

    name = "edmdc"

    def __init__(self, params: EDMDcParams | None = None) -> None:
        self.params = params if params is not None else EDMDcParams()
        if not isinstance(self.params, EDMDcParams):
            raise C3DInputError(f"params must be EDMDcParams, got {type(self.params).__name__}")
        super().__init__(ridge=self.params.ridge, affine=self.params.affine,
                         input_delay_steps=self.params.input_delay_steps)
        self._exponents: np.ndarray | None = None
        self._centres: np.ndarray | None = None
        self._width = 1.0
        self._phi0: np.ndarray | None = None

    @property
    def r(self) -> int:
        """Lifted dimension."""
        extra = 2 * self.input_delay_steps
        if self._exponents is not None:
            return 3 + len(self._exponents) + extra
        if self._centres is not None:
            return 3 + len(self._centres) + extra
        return 0

    def _dictionary(self, x: np.ndarray) -> np.ndarray:
        if self.params.kind == "poly":
            return np.prod(x[:, None, :] ** self._exponents[None, :, :], axis=2)
        d2 = ((x[:, None, :] - self._centres[None, :, :]) ** 2).sum(axis=2)
        return np.exp(-0.5 * d2 / self._width**2) - self._phi0

    def _lift_impl(self, arr: np.ndarray) -> np.ndarray:
        x = arr / self._scale
        return np.hstack([x, self._dictionary(x)])

    def fit(self, data: TransitionSet) -> "EDMDc":
        """Fit the dictionary and ``A, B`` (eq. (12)) on ``data``; returns ``self``."""
        if not isinstance(data, TransitionSet):
            raise C3DInputError(f"fit takes a TransitionSet, got {type(data).__name__}")
        self._scale = _scale_of(data.nu)
        x = data.nu / self._scale
        p = self.params
        if p.kind == "poly":
            exps = [e for e in itertools.product(range(p.degree + 1), repeat=3) if 2 <= sum(e) <= p.degree]
            self._exponents = np.array(sorted(exps, key=lambda e: (sum(e), tuple(-v for v in e))), dtype=float)
            self._centres = None
        else:
            rng = np.random.default_rng(p.seed)
            pool = x[rng.permutation(len(x))[: min(len(x), 2000)]]
            centres = [pool[0]]
            dist = np.linalg.norm(pool - pool[0], axis=1)
            for _ in range(min(p.n_rbf, len(pool)) - 1):
                i = int(np.argmax(dist))
                centres.append(pool[i])
                dist = np.minimum(dist, np.linalg.norm(pool - pool[i], axis=1))
            self._centres = np.array(centres)
            gaps = np.linalg.norm(self._centres[:, None] - self._centres[None], axis=2)
            self._width = float(np.median(gaps[gaps > 0])) if np.any(gaps > 0) else 1.0
            self._phi0 = np.exp(-0.5 * (self._centres**2).sum(axis=1) / self._width**2)
            self._exponents = None
        check_training_data(data.nu, data.a, r=self.r)
        self._fit_lifted(data, what="EDMDc dictionary on the training data")
        self._C = np.hstack([np.diag(self._scale), np.zeros((3, self.r - 3))])
        return self

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model atomically as ``.npz``."""
        self._require_fitted()
        p = self.params
        arrays = {"format": np.array(_NPZ_FORMAT), "kind": np.array("edmdc"), "A": self._A, "B": self._B,
                  "C": self._C, "d": self._d, "affine": np.array(p.affine), "scale": self._scale, "dict_kind": np.array(p.kind), "degree": np.array(p.degree),
                  "n_rbf": np.array(p.n_rbf), "ridge": np.array(p.ridge), "seed": np.array(p.seed),
                  "width": np.array(self._width), "input_delay_steps": np.array(p.input_delay_steps)}
        if self._exponents is not None:
            arrays["exponents"] = self._exponents
        else:
            arrays["centres"] = self._centres
            arrays["phi0"] = self._phi0
        return _save_npz(Path(path), arrays)

    @classmethod
    def _from_arrays(cls, z: dict) -> "EDMDc":
        m = cls(EDMDcParams(kind=str(z["dict_kind"]), degree=int(z["degree"]), n_rbf=int(z["n_rbf"]),
                            ridge=float(z["ridge"]), seed=int(z["seed"]), affine=bool(z["affine"]),
                            input_delay_steps=int(z["input_delay_steps"]) if "input_delay_steps" in z else 0))
        m._A, m._B, m._C, m._d, m._scale = z["A"], z["B"], z["C"], z["d"], z["scale"]
        m._width = float(z["width"])
        if "exponents" in z:
            m._exponents = z["exponents"]
        else:
            m._centres, m._phi0 = z["centres"], z["phi0"]
        return m

    def __repr__(self) -> str:
        return f"EDMDc({self.params!r})"


def load_linear(path: str | os.PathLike) -> DMDc:
    """Load a :class:`DMDc` or :class:`EDMDc` written by ``save``; :class:`ModelFileError` on a bad file."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:
        raise ModelFileError(f"{path}: not a readable model file ({type(exc).__name__}: {exc})") from None
    if str(arrays.get("format", "")) != _NPZ_FORMAT:
        raise ModelFileError(f"{path}: not a c3d linear Koopman model (format {str(arrays.get('format'))!r})")
    kind = str(arrays.get("kind", ""))
    try:
        model = {"dmdc": DMDc, "edmdc": EDMDc}[kind]._from_arrays(arrays)
    except KeyError as exc:
        raise ModelFileError(f"{path}: missing or unknown entry {exc}") from None
    except (C3DInputError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: bad model parameters ({exc})") from None
    r = model._A.shape[0] if model._A.ndim == 2 else -1
    if model._A.shape != (r, r) or model._B.shape != (r, 2) or model._C.shape != (3, r):
        raise ModelFileError(f"{path}: inconsistent matrix shapes A {model._A.shape}, B {model._B.shape}, C {model._C.shape}")
    if np.shape(model._scale) != (3,) or np.shape(model._d) not in ((r,), (r, 1)):
        raise ModelFileError(f"{path}: inconsistent shapes of scale {np.shape(model._scale)} or d {np.shape(model._d)}")
    for name, value in (("A", model._A), ("B", model._B), ("C", model._C), ("d", model._d), ("scale", model._scale)):
        if not np.issubdtype(np.asarray(value).dtype, np.number) or not np.all(np.isfinite(value)):
            raise ModelFileError(f"{path}: {name} must hold finite numbers")
    if not np.all(model._scale > 0):
        raise ModelFileError(f"{path}: scale must be > 0, got {np.asarray(model._scale).tolist()}")
    return model
