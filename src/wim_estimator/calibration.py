"""Site calibration: what the nominal model gets wrong about this site, from reference passages.

Practice (OIML R 106, EN 15654-3; bridge-WIM influence-line calibration): run
a train of known static axle loads over the site a few times at different
speeds, and correct the model so that it reproduces those passages.

What is learnt, per channel j, is a correction of its influence function

    f_j(x, v) -> (1 + g_j) f_j(x, v) + s_j df_j/dx(x, v) + sum_m c_jm H_v[phi_m](x)

- ``g_j``: the channel's sensitivity (gain) error;
- ``s_j``: a position (or lag) error of the channel, m;
- ``phi_m``: hat functions of the position every ``knot_step_m`` over the
  static influence zone, i.e. a free low-dimensional correction of the
  quasi-static influence line (a stiffer or softer sleeper, a different
  bending stiffness of the rail nearby); ``H_v[.]`` passes a quasi-static
  shape through the same sensor G(s) and conditioning filter as the basis
  at speed v (`wim_estimator.basis.through_chain`), so the correction learnt at
  the reference speeds applies at any speed.

With the reference loads known the model is linear in (g, s, c) and each
channel is fitted on its own by least squares over all reference passages,
with one nuisance offset per passage and channel and a small ridge on ``c``
(the hat functions of the zone edges are barely excited).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wim_estimator.basis import (
    AxlePositions,
    Basis,
    BasisConfig,
    as_positions,
    position_grid,
    through_chain,
)
from wim_estimator.errors import CalibrationError

CALIBRATION_VERSION = 1


@dataclass(frozen=True, eq=False)
class ReferencePassage:
    """One passage of the reference train.

    samples : (n_ch, n_s) recorded samples (conditioned, as the estimator sees them).
    axle_x_m : (n_axles, n_s) axle positions at every sample time (m), or an
        `AxlePositions` (e.g. `RigidAxles`).
    axle_speed_mps : (n_axles,) speeds (m/s).
    loads_n : (n_axles,) known static loads on the instrumented rail (N).
    """

    samples: np.ndarray
    axle_x_m: np.ndarray | AxlePositions
    axle_speed_mps: np.ndarray
    loads_n: np.ndarray


@dataclass(frozen=True, eq=False)
class SiteCalibration:
    """The learnt correction (see module doc) and the basis it applies to.

    basis_key : key of the nominal basis configuration it was fitted against.
    channel_x_m : (n_ch,) channel positions (m).
    knots_x_m : (n_m,) centres of the hat functions (relative position, m).
    gain, shift_m : (n_ch,) g_j and s_j.
    coef : (n_ch, n_m) c_jm.
    rms_before, rms_after : (n_ch,) residual RMS of the reference passages with
        the nominal and the corrected basis (channel unit).
    n_passages : reference passages used.
    """

    basis_key: str
    channel_x_m: np.ndarray
    knots_x_m: np.ndarray
    gain: np.ndarray
    shift_m: np.ndarray
    coef: np.ndarray
    rms_before: np.ndarray
    rms_after: np.ndarray
    n_passages: int

    def to_json(self) -> str:
        doc = {
            "version": CALIBRATION_VERSION,
            "basis_key": self.basis_key,
            "n_passages": self.n_passages,
            **{
                name: np.asarray(getattr(self, name)).tolist()
                for name in (
                    "channel_x_m", "knots_x_m", "gain", "shift_m", "coef",
                    "rms_before", "rms_after",
                )
            },
        }
        return json.dumps(doc, indent=1)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> SiteCalibration:
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise CalibrationError(str(path), f"not a readable calibration file ({exc})") from exc
        if not isinstance(doc, dict) or doc.get("version") != CALIBRATION_VERSION:
            raise CalibrationError(f"{path}.version", f"must be {CALIBRATION_VERSION}")
        try:
            arrays = {
                k: np.asarray(doc[k], dtype=np.float64)
                for k in ("channel_x_m", "knots_x_m", "gain", "shift_m", "coef",
                          "rms_before", "rms_after")
            }
            cal = cls(basis_key=str(doc["basis_key"]), n_passages=int(doc["n_passages"]),
                      **arrays)
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(str(path), f"missing or bad field ({exc})") from exc
        n_ch = cal.channel_x_m.size
        if cal.coef.shape != (n_ch, cal.knots_x_m.size):
            raise CalibrationError(f"{path}.coef", f"must be ({n_ch}, {cal.knots_x_m.size})")
        return cal


def hat_shapes(config: BasisConfig, knots_x_m: np.ndarray) -> np.ndarray:
    """(n_m, n_x) hat functions centred on ``knots_x_m`` on the basis position grid."""
    grid = position_grid(config)
    h = float(knots_x_m[1] - knots_x_m[0]) if knots_x_m.size > 1 else 1.0
    return np.maximum(0.0, 1.0 - np.abs(grid[None, :] - knots_x_m[:, None]) / h)


def fit_calibration(
    passages: Sequence[ReferencePassage],
    basis: Basis,
    config: BasisConfig,
    *,
    zone_m: tuple[float, float] = (-4.2, 4.2),
    knot_step_m: float = 0.3,
    ridge: float = 1e-3,
) -> SiteCalibration:
    """Fit the per-channel correction of ``basis`` (built from ``config``) to the passages.

    Parameters
    ----------
    passages : 1 to 5 (or more) reference passages, preferably at different speeds.
    zone_m : relative positions covered by the hat functions (m).
    knot_step_m : spacing of the hat functions (m).
    ridge : Tikhonov weight of ``c`` relative to the mean diagonal of the normal matrix.
    """
    if not passages:
        raise CalibrationError("calibration.passages", "needs at least one reference passage")
    if basis.key != config.key():
        raise CalibrationError("calibration.basis", "basis does not match its configuration")
    knots = np.arange(zone_m[0], zone_m[1] + 1e-9, knot_step_m)
    shapes = Basis(np.zeros(knots.size), basis.x0_m, basis.dx_m, basis.speed_mps,
                   through_chain(hat_shapes(config, knots), config))
    n_ch = basis.n_channels
    n_m = knots.size
    n_p = len(passages)
    # per channel: normal equations over [g, s, c_1..c_m, offsets_1..offsets_p]
    n_par = 2 + n_m + n_p
    normal = np.zeros((n_ch, n_par, n_par))
    rhs = np.zeros((n_ch, n_par))
    ss0 = np.zeros(n_ch)
    count = 0
    for p, ref in enumerate(passages):
        y, ax, v, a = _checked(ref, n_ch, p)
        n_s = y.shape[1]
        F, D = basis.design(ax, v)
        base = (F @ a).reshape(n_ch, n_s)
        slope = (D @ a).reshape(n_ch, n_s)
        res = y - base
        res -= res.mean(axis=1, keepdims=True)
        ss0 += np.sum(res**2, axis=1)
        count += n_s
        for j in range(n_ch):
            rel = ax.adjusted(-float(basis.channel_x_m[j]), 1.0, 0.0)  # x - x_j
            sh = (shapes.design(rel, v)[0] @ a).reshape(n_m, n_s)
            X = np.zeros((n_par, n_s))
            X[0], X[1], X[2 : 2 + n_m] = base[j], slope[j], sh
            X[2 + n_m + p] = 1.0
            normal[j] += X @ X.T
            rhs[j] += X @ (y[j] - base[j])
    theta = np.zeros((n_ch, n_par))
    for j in range(n_ch):
        lam = ridge * float(np.trace(normal[j])) / n_par
        reg = np.zeros(n_par)
        reg[2 : 2 + n_m] = lam
        theta[j] = np.linalg.solve(normal[j] + np.diag(reg), rhs[j])
    rms_after = _rms_after(passages, basis, theta, shapes, n_m)
    return SiteCalibration(
        basis_key=basis.key,
        channel_x_m=basis.channel_x_m.copy(),
        knots_x_m=knots,
        gain=theta[:, 0],
        shift_m=theta[:, 1],
        coef=theta[:, 2 : 2 + n_m],
        rms_before=np.sqrt(ss0 / count),
        rms_after=rms_after,
        n_passages=n_p,
    )


def _checked(
    ref: ReferencePassage, n_ch: int, p: int
) -> tuple[np.ndarray, AxlePositions, np.ndarray, np.ndarray]:
    y = np.asarray(ref.samples, dtype=np.float64)
    pos = as_positions(ref.axle_x_m)
    v = np.asarray(ref.axle_speed_mps, dtype=np.float64)
    a = np.asarray(ref.loads_n, dtype=np.float64)
    if y.ndim != 2 or y.shape[0] != n_ch:
        raise CalibrationError(f"calibration.passages[{p}].samples", f"must be ({n_ch}, n_s)")
    if (pos.n_axles, pos.n_samples) != (a.size, y.shape[1]) or v.shape != (a.size,):
        raise CalibrationError(f"calibration.passages[{p}]", "axle_x_m, speeds, loads disagree")
    if not np.all(np.isfinite(y)):
        raise CalibrationError(f"calibration.passages[{p}].samples", "must be finite")
    return y, pos, v, a


def _rms_after(
    passages: Sequence[ReferencePassage], basis: Basis, theta: np.ndarray, shapes: Basis,
    n_m: int,
) -> np.ndarray:
    corrected = apply_correction(basis, theta[:, 0], theta[:, 1], theta[:, 2 : 2 + n_m],
                                 shapes.values)
    ss = np.zeros(basis.n_channels)
    count = 0
    for p, ref in enumerate(passages):
        y, ax, v, a = _checked(ref, basis.n_channels, p)
        res = y - (corrected.design(ax, v)[0] @ a).reshape(y.shape)
        res -= res.mean(axis=1, keepdims=True)
        ss += np.sum(res**2, axis=1)
        count += y.shape[1]
    return np.sqrt(ss / count)


def apply_correction(
    basis: Basis, gain: np.ndarray, shift_m: np.ndarray, coef: np.ndarray,
    shape_values: np.ndarray,
) -> Basis:
    """The corrected table (module doc); ``shape_values`` (n_v, n_m, n_x) from `through_chain`."""
    vals = (
        basis.values * (1.0 + gain[None, :, None])
        + np.gradient(basis.values, basis.dx_m, axis=2) * shift_m[None, :, None]
        + np.einsum("jm,vmx->vjx", coef, shape_values)
    )
    return basis.with_values(vals, f"{basis.key}+cal")


def calibrated_basis(basis: Basis, calibration: SiteCalibration, config: BasisConfig) -> Basis:
    """``basis`` corrected by ``calibration`` (checked to belong to the same configuration)."""
    if calibration.basis_key != basis.key:
        raise CalibrationError(
            "calibration.basis_key",
            f"calibration was fitted for basis {calibration.basis_key}, this site's is {basis.key}",
        )
    shapes = through_chain(hat_shapes(config, calibration.knots_x_m), config)
    return apply_correction(basis, calibration.gain, calibration.shift_m, calibration.coef,
                            shapes)
