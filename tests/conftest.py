"""Shared pytest fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    """Folder of the reference data, taken from ``$HEMOLIB_REFERENCE_DATA``.

    Tests using it are skipped when the variable is unset or names no folder,
    except under continuous integration (``$CI`` set), where missing reference
    data is a failure so that the comparisons cannot be skipped silently.
    """
    value = os.environ.get("HEMOLIB_REFERENCE_DATA")
    in_ci = bool(os.environ.get("CI"))
    if not value:
        if in_ci:
            pytest.fail("HEMOLIB_REFERENCE_DATA is not set but CI is: the reference "
                        "comparisons must run in CI")
        pytest.skip("HEMOLIB_REFERENCE_DATA is not set: reference comparisons skipped")
    path = Path(value)
    if not path.is_dir():
        message = f"HEMOLIB_REFERENCE_DATA = {value!r} is not a folder"
        if in_ci:
            pytest.fail(f"{message}; the reference comparisons must run in CI")
        pytest.skip(f"{message}: reference comparisons skipped")
    return path


@pytest.fixture(scope="session")
def reference_inflow(reference_dir: Path) -> Path:
    """The reference's inflow file ``Qin.dat``."""
    return reference_dir / "Qin.dat"



@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """A small Windkessel ensemble on a coarse grid (fast), shared by several test modules."""
    from helpers import coarse_windkessel

    from hemolib import parameter_space
    from hemolib.ensemble import run_ensemble

    params = parameter_space("windkessel").sample(80, seed=21)
    return run_ensemble("windkessel", params, store=tmp_path_factory.mktemp("small") / "store",
                        settings=coarse_windkessel(), workers=2, progress=False)
