"""Where lemo-phys finds its shipped data and writes its caches.

Caches (Anny's model data, scene SDF grids, convex decompositions, synthesised demo
recordings) live under ``$XDG_CACHE_HOME/lemo-phys`` (default ``~/.cache/lemo-phys``),
or under ``$LEMO_PHYS_CACHE`` when that is set. Nothing is ever written inside the
source tree or ``../shared``.
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_DIR = PACKAGE_DIR.parent


def find_priors_dir() -> Path:
    """The folder of the shipped priors (trained weights and their model cards).

    In order: ``$LEMO_PHYS_PRIORS``; ``priors/`` beside the package (a source checkout or an
    editable install); ``<data prefix>/share/lemo-phys/priors`` where a built wheel installs
    it (the environment's prefix, then the user base for ``pip install --user``). When none
    exists, the checkout path is returned, so that a missing file is reported with the path
    a source checkout would use.
    """
    import site
    import sysconfig

    env = os.environ.get("LEMO_PHYS_PRIORS")
    if env:
        return Path(env)
    candidates = [REPO_DIR / "priors", Path(sysconfig.get_path("data")) / "share" / "lemo-phys" / "priors"]
    user_base = site.getuserbase()
    if user_base:
        candidates.append(Path(user_base) / "share" / "lemo-phys" / "priors")
    return next((c for c in candidates if c.is_dir()), candidates[0])


PRIORS_DIR = find_priors_dir()
MJCF_DIR = REPO_DIR / "mjcf"
PACKAGE_DATA_DIR = PACKAGE_DIR / "data"


def cache_dir(*parts: str, create: bool = True) -> Path:
    """Return ``<cache root>/<parts...>``, creating it unless ``create`` is False.

    The root is ``$LEMO_PHYS_CACHE`` if set, else ``$XDG_CACHE_HOME/lemo-phys``, else
    ``~/.cache/lemo-phys``.
    """
    root_env = os.environ.get("LEMO_PHYS_CACHE")
    if root_env:
        root = Path(root_env)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        root = (Path(xdg) if xdg else Path.home() / ".cache") / "lemo-phys"
    path = root.joinpath(*parts)
    if create:
        path.mkdir(parents=True, exist_ok=True)
    return path


def shared_dir() -> Path | None:
    """The development data folder ``../shared`` beside the repository, if present.

    Only tests, benchmarks and asset-building scripts use it; the installed tool never
    needs it at run time.
    """
    env = os.environ.get("LEMO_PHYS_SHARED")
    candidate = Path(env) if env else REPO_DIR.parent / "shared"
    return candidate if candidate.is_dir() else None
