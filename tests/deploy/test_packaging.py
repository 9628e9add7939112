"""pyproject.toml: an SPDX licence string and a bounded range for every dependency.

An unbounded dependency lets a new major release break an install that worked yesterday; a
missing lower bound lets an old one in without the APIs the code uses.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement

PYPROJECT = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())
PROJECT = PYPROJECT["project"]
REQUIREMENTS = [
    *(("dependencies", r) for r in PROJECT["dependencies"]),
    *((f"extra {x}", r) for x, reqs in PROJECT["optional-dependencies"].items() for r in reqs),
    *(("build-system", r) for r in PYPROJECT["build-system"]["requires"]),
]


def test_license_is_an_spdx_expression() -> None:
    # a table ({text = ...}) is deprecated by setuptools (PEP 639)
    assert PROJECT["license"] == "Apache-2.0"


@pytest.mark.parametrize(("where", "spec"), REQUIREMENTS, ids=[r for _, r in REQUIREMENTS])
def test_every_dependency_is_bounded_below_and_above(where: str, spec: str) -> None:
    req = Requirement(spec)
    ops = {s.operator for s in req.specifier}
    assert ops & {">=", ">", "~=", "=="}, f"{where}: {spec} has no lower bound"
    assert ops & {"<", "<=", "~=", "=="}, f"{where}: {spec} has no upper bound"


def test_the_ros_extra_is_also_in_dev() -> None:
    extras = PROJECT["optional-dependencies"]
    ros = {Requirement(r).name for r in extras["ros"]}
    assert ros == {"rosbags"} and ros <= {Requirement(r).name for r in extras["dev"]}
