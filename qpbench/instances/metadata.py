"""Checks of an instance file's metadata (`problems/README.md`, "Instance files").

The QP keys are checked by the readers (:mod:`qpbench.instances.format`,
:mod:`qpbench.instances.sparse_file`); the metadata that the benchmark reads
back (the deadline ``tau``, the horizons that shape a warm start, the step
index) is checked here, so that a file with a wrong type or range is skipped
by name instead of stopping a run halfway or marking every row a deadline miss.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from qpbench.errors import InstanceError

logger = logging.getLogger(__name__)

#: Scalar metadata: key → (must be a whole number, smallest value, value may equal it).
_SCALARS: dict[str, tuple[bool, float, bool]] = {
    "tau": (False, 0.0, False),  # s, finite and > 0
    "t": (False, 0.0, True),  # s, finite and >= 0
    "k": (True, 0.0, True),
    "N": (True, 1.0, True),
    "Nu": (True, 1.0, True),
}
#: Numeric array metadata (finite numbers; the shapes depend on the scheme).
_ARRAYS = (
    "theta",
    "u_prev",
    "r_d",
    "Q_diag",
    "R1_diag",
    "R2_diag",
    "theta_min",
    "theta_max",
    "dtheta_min",
    "dtheta_max",
    "ddtheta_min",
    "ddtheta_max",
)
#: The schemes an instance file may name.
SCHEMES = ("rhc", "man", "mvn")


def _scalar(path: Path, key: str, value: np.ndarray) -> float:
    whole, lowest, inclusive = _SCALARS[key]
    kind = "a whole number" if whole else "a number"
    if value.shape != () or value.dtype.kind not in "iuf":
        raise InstanceError(
            path, f"metadata {key!r} must be {kind}, got {value.dtype} of shape {value.shape}"
        )
    x = float(value)
    if whole and math.isfinite(x) and not x.is_integer():
        raise InstanceError(path, f"metadata {key!r} must be {kind}, got {x}")
    if not math.isfinite(x) or x < lowest or (x == lowest and not inclusive):
        bound = f">= {lowest:g}" if inclusive else f"> {lowest:g}"
        raise InstanceError(path, f"metadata {key!r} must be finite and {bound}, got {x}")
    return x


def check_metadata(path: Path | str, meta: Mapping[str, np.ndarray]) -> None:
    """Refuse metadata of a wrong type or range.

    Raises
    ------
    InstanceError
        Naming the key: ``tau`` not a finite number > 0 s, ``t`` not finite
        >= 0 s, ``k`` not a whole number >= 0, ``N``/``Nu`` not whole numbers
        >= 1 with ``Nu <= N``, a known array that is not finite numbers, or an
        unknown ``scheme``.
    """
    path = Path(path)
    values = {key: _scalar(path, key, np.asarray(meta[key])) for key in _SCALARS if key in meta}
    if "N" in values and "Nu" in values and values["Nu"] > values["N"]:
        raise InstanceError(path, f"metadata 'Nu' = {values['Nu']:g} > 'N' = {values['N']:g}")
    for key in _ARRAYS:
        if key not in meta:
            continue
        arr = np.asarray(meta[key])
        if arr.dtype.kind not in "iuf" or not np.all(np.isfinite(arr)):
            raise InstanceError(path, f"metadata {key!r} must hold finite numbers")
    if "scheme" in meta:
        scheme = np.asarray(meta["scheme"])
        if scheme.shape != () or scheme.dtype.kind != "U" or str(scheme) not in SCHEMES:
            raise InstanceError(path, f"metadata 'scheme' must be one of {', '.join(SCHEMES)}")
