"""Range checks of physical values at the boundary: options and motion files a user gives.

Each check raises :class:`lemo_phys.errors.InputError` naming the flag or the file and key,
the value found and the range allowed, so the CLI prints one line and exits 2 before any work.

Motion files (AMASS-style npz: world z-up, metres, axis-angle radians):

* ``trans``, ``root_orient``, ``poses`` (and AMASS's ``pose_body``) must be stored as floats:
  an integer array (e.g. int8 translations) has lost its precision (whole metres, whole
  radians) and is refused rather than silently converted;
* Anny ``betas`` are phenotype values in [0, 1] (gender, age, muscle, weight, height,
  proportions); values outside build bodies no one has (betas 7.0: a 142 kg body); fits
  may step :data:`ANNY_BETA_TOLERANCE` past the bounds (a soft box penalty keeps them in);
  SMPL-X / SMPL-H shape coefficients are in standard deviations and must lie within
  :data:`MAX_PCA_BETA`;
* an axis-angle rotation longer than :data:`MAX_AXIS_ANGLE_RAD` (about 16 turns) is not a
  pose but a unit or data error (e.g. degrees where radians are due, 1e6 rad).

Nothing heavy is imported at module level (the CLI imports this for option checks).
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING, Any

from lemo_phys.errors import InputFileError, OptionError

if TYPE_CHECKING:
    from lemo_phys.io.amass import AmassMotion

#: the longest axis-angle vector (radians) a pose may hold; |r| > 2*pi is a redundant but valid
#: encoding, > 100 rad (16 turns) is a data error (degrees read as radians reach 180-360)
MAX_AXIS_ANGLE_RAD = 100.0
#: Anny's phenotype betas are defined on [0, 1]
ANNY_BETA_RANGE = (0.0, 1.0)
#: |beta| bound of PCA shape spaces (SMPL-X, SMPL-H), in standard deviations
MAX_PCA_BETA = 10.0
#: motion keys that must be stored as floating-point numbers
MOTION_FLOAT_KEYS: tuple[str, ...] = ("trans", "root_orient", "poses", "pose_body")
#: how far past [0, 1] a stored Anny beta may lie: fits keep [0, 1] with a soft box penalty
#: and can step a little past it
ANNY_BETA_TOLERANCE = 0.05


def check_number(value: Any, flag: str, *, minimum: float | None = None, maximum: float | None = None,
                 above: float | None = None) -> float:  # fmt: skip
    """``value`` as a float, or :class:`InputError` when it is not finite or out of range.

    Args:
        value: the number given.
        flag: the option as the user typed it (``--mu``), named in the message.
        minimum, maximum: inclusive bounds (None: unbounded).
        above: exclusive lower bound (``value > above``).
    """
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise OptionError(f"{flag} must be a number, got {value!r}") from None
    want = []
    if minimum is not None:
        want.append(f">= {minimum:g}")
    if above is not None:
        want.append(f"> {above:g}")
    if maximum is not None:
        want.append(f"<= {maximum:g}")
    bound = " and ".join(want)
    if not math.isfinite(x):
        raise OptionError(f"{flag} must be a finite number{' ' + bound if bound else ''}, got {value!r}")
    if (minimum is not None and x < minimum) or (maximum is not None and x > maximum) or (above is not None and x <= above):
        raise OptionError(f"{flag} must be {bound}, got {value!r}")
    return x


def check_count(value: Any, flag: str, minimum: int = 0) -> int:
    """``value`` as an int ``>= minimum``, or :class:`InputError` naming ``flag``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise OptionError(f"{flag} must be a whole number >= {minimum}, got {value!r}")
    if value < minimum:
        raise OptionError(f"{flag} must be >= {minimum}, got {value}")
    return value


def npz_dtypes(path: str | os.PathLike[str]) -> dict[str, Any]:
    """``{key: numpy dtype}`` of the arrays of an ``.npz``, read from the array headers only.

    Members that cannot be parsed are left out (the motion reader reports them).
    """
    import zipfile

    import numpy as np

    out: dict[str, Any] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                try:
                    with zf.open(info) as fh:
                        major, _ = np.lib.format.read_magic(fh)
                        read = np.lib.format.read_array_header_1_0 if major == 1 else np.lib.format.read_array_header_2_0
                        _, _, dtype = read(fh)
                except Exception:  # noqa: BLE001 - reported by the reader
                    continue
                out[info.filename[:-4]] = dtype
    except (OSError, zipfile.BadZipFile, ValueError):
        return {}
    return out


def check_motion_dtypes(path: str | os.PathLike[str]) -> None:
    """:class:`InputError` when a pose or translation key of the motion file is not stored as floats."""
    for key, dtype in npz_dtypes(path).items():
        if key in MOTION_FLOAT_KEYS and dtype.kind != "f":
            raise InputFileError(
                f"{path}: key '{key}' is stored as {dtype} (integers); translations (metres) and axis-angle "
                "rotations (radians) must be floating-point numbers, write them as float32 or float64"
            )


def check_motion_values(motion: AmassMotion, where: str = "") -> AmassMotion:
    """:class:`InputFileError` when a motion's betas or rotations are outside their physical range.

    Returns ``motion`` unchanged.
    """
    import numpy as np

    where = where or getattr(motion, "source", "") or "motion"
    betas = np.asarray(motion.betas, dtype=np.float64).reshape(-1)
    if not np.isfinite(betas).all():
        raise InputFileError(f"{where}: key 'betas' is not finite")
    if str(motion.body_model).lower() == "anny":
        lo, hi = ANNY_BETA_RANGE
        bad = np.flatnonzero((betas < lo - ANNY_BETA_TOLERANCE) | (betas > hi + ANNY_BETA_TOLERANCE))
        if bad.size:
            i = int(bad[0])
            raise InputFileError(
                f"{where}: Anny betas[{i}] = {betas[i]:g} is outside [0, 1] (Anny's six phenotype values: gender, age, "
                "muscle, weight, height, proportions; each in [0, 1])"
            )
    elif betas.size:
        i = int(np.argmax(np.abs(betas)))
        if abs(betas[i]) > MAX_PCA_BETA:
            raise InputFileError(
                f"{where}: betas[{i}] = {betas[i]:g} is beyond +-{MAX_PCA_BETA:g} standard deviations of the "
                f"{motion.body_model} shape space"
            )
    for key in ("root_orient", "poses"):
        arr = np.asarray(getattr(motion, key), dtype=np.float64)
        if not arr.size:
            continue
        norms = np.linalg.norm(arr.reshape(arr.shape[0], -1, 3), axis=-1)
        if not np.isfinite(norms).all():
            continue  # non-finite values are the reader's / validate_motion's message
        worst = np.unravel_index(int(np.argmax(norms)), norms.shape)
        if norms[worst] > MAX_AXIS_ANGLE_RAD:
            raise InputFileError(
                f"{where}: key '{key}' holds a {norms[worst]:.3g} rad rotation (frame {int(worst[0])}, joint {int(worst[1])}); "
                f"axis-angle rotations are radians and longer than {MAX_AXIS_ANGLE_RAD:g} rad is a data error (degrees?)"
            )
    return motion


def read_motion_checked(path: str | os.PathLike[str]) -> AmassMotion:
    """Read a motion ``.npz`` for a command that puts the body into a scene, with every boundary check.

    :func:`lemo_phys.io.amass.read_amass`, then metres (:func:`~lemo_phys.io.amass.check_metres`),
    float storage (:func:`check_motion_dtypes`) and physical ranges (:func:`check_motion_values`).
    """
    from lemo_phys.io.amass import check_metres, read_amass

    motion = check_metres(read_amass(path), str(path))
    check_motion_dtypes(path)
    return check_motion_values(motion, str(path))


__all__ = [
    "ANNY_BETA_RANGE", "ANNY_BETA_TOLERANCE", "MAX_AXIS_ANGLE_RAD", "MAX_PCA_BETA", "MOTION_FLOAT_KEYS", "check_count", "check_motion_dtypes",
    "check_motion_values", "check_number", "npz_dtypes", "read_motion_checked",
]  # fmt: skip
