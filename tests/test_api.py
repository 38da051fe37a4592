"""The top-level names of the package and what ``import hemolib`` loads."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import hemolib

LAZY = {"run_ensemble": "ensemble", "load_dataset": "datasets", "Dataset": "datasets",
        "PCAPCE": "emulator", "fit_emulators": "emulator", "sobol_indices": "sensitivity",
        "pointwise_sobol": "sensitivity", "cached_ensembles": "ensemble_cache",
        "identify": "identification"}
HEAVY = ("hemolib.emulator", "hemolib.sensitivity", "hemolib.ensemble", "chaospy", "sklearn")


def test_import_stays_light():
    script = ("import json, sys, hemolib; "
              f"print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))")
    root = str(Path(hemolib.__file__).resolve().parents[1])
    env = os.environ | {"PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          env=env, check=True)
    assert json.loads(proc.stdout) == []


@pytest.mark.parametrize("name, module", LAZY.items())
def test_lazy_names_are_the_submodules_objects(name, module):
    assert name in hemolib.__all__ and name in dir(hemolib)
    assert getattr(hemolib, name) is getattr(importlib.import_module(f"hemolib.{module}"), name)


def test_unknown_attribute():
    with pytest.raises(AttributeError, match="has no attribute 'fit_emulator'"):
        getattr(hemolib, "fit_emulator")
