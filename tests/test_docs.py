"""The README and docstrings stay true to the code."""

from __future__ import annotations

import dataclasses
import doctest
import pathlib
import re

import mapf_env
from mapf_env.config import NavigationConfig

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def test_readme_options_table_matches_the_config() -> None:
    text = README.read_text()
    defaults = NavigationConfig()
    for f in dataclasses.fields(NavigationConfig):
        row = re.search(rf"^\| `{f.name}` \| (.+?) \| (.+?) \|", text, flags=re.MULTILINE)
        assert row, f"README has no row for option {f.name}"
        assert row.group(1) == repr(getattr(defaults, f.name)), f.name
        assert row.group(2) == f.metadata["source"], f.name


def test_package_docstring_example_runs() -> None:
    failures, attempted = doctest.testmod(mapf_env, verbose=False)
    assert attempted > 0 and failures == 0
