"""Shared fixtures of the core tests: the paper scenario's params file and its node sections."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest

from hydro_common.params_file import node_params, read_params_file

REPO = Path(__file__).resolve().parents[1]
PAPER_CONFIG = REPO / "config" / "wrist_3dof.yaml"


@pytest.fixture(scope="session")
def paper_sections() -> dict[str, dict[str, Any]]:
    """Every section of config/wrist_3dof.yaml (read once; copy before changing)."""
    return read_params_file(PAPER_CONFIG)


@pytest.fixture
def sections(paper_sections: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """A private copy of the paper sections, free to modify."""
    return copy.deepcopy(paper_sections)


@pytest.fixture
def plant_values(sections: dict[str, dict[str, Any]]) -> dict[str, Any]:
    return node_params(sections, "plant")


@pytest.fixture
def controller_values(sections: dict[str, dict[str, Any]]) -> dict[str, Any]:
    return node_params(sections, "controller")
