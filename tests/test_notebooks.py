"""The analysis notebooks: ordered, parameterised, stored without outputs; the pipeline selects them."""

from __future__ import annotations

import nbformat
import pytest

from hemolib.pipeline import NOTEBOOKS, QUICK, notebooks, select

EXPECTED = ["01_emulator_accuracy", "02_sensitivity", "03_windkessel_profiles",
            "04_structured_tree_profiles", "05_simulator_check"]


def test_notebooks_are_numbered_in_order():
    assert [p.stem for p in notebooks()] == EXPECTED


@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_has_parameters_and_no_outputs(name):
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1
    assert "output_dir" in tagged[0].source and "data_dir" in tagged[0].source
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, "strip the outputs"
    # quick-mode overrides only name existing parameters
    names = {line.split("=")[0].strip() for line in tagged[0].source.splitlines() if "=" in line}
    assert set(QUICK.get(name, {})) <= names


def test_select_by_number_and_name():
    assert [p.stem for p in select(["02", "05_simulator_check"])] == [EXPECTED[1], EXPECTED[4]]
    with pytest.raises(SystemExit, match="unknown notebook"):
        select(["07"])
