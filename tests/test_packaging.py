"""pyproject.toml: the licence as an SPDX string (issue 25.7: pip warned that `project.license` as a table is
deprecated), with a setuptools that reads it."""
import re
import tomllib
from pathlib import Path

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def test_license_is_an_spdx_string_and_setuptools_reads_it():
    data = tomllib.loads(PYPROJECT.read_text())
    assert data["project"]["license"] == "Apache-2.0", "the project's licence is Apache-2.0, as an SPDX string"
    assert not any(c.startswith("License ::") for c in data["project"].get("classifiers", [])), \
        "a licence classifier beside an SPDX string is an error for setuptools"
    req = next(r for r in data["build-system"]["requires"] if r.startswith("setuptools"))
    m = re.match(r"setuptools>=(\d+)", req)
    assert m and int(m.group(1)) >= 77, f"{req}: SPDX licence strings need setuptools >= 77"
