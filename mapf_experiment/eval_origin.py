"""What a ``mapf-eval`` result was made from: the scenario family it ran on and the code.

A policy trained on one scenario family (``--env-option scenario=rooms`` at training) used to
be evaluated on the open map unless the user repeated the option, and its rows did not say
which map they came from. So:

- `evaluation_options`: a trained run is evaluated on the family it was trained on unless
  ``--env-option scenario=...`` says otherwise; then one warning names both families (a
  generalization test is a legitimate choice, but never a silent one);
- `origin_columns`: every row and every summary row gets ``scenario`` (the family played)
  and ``commit`` (the git commit of the code, `mapf_common.provenance`), so that rows from
  different maps or code versions cannot be mixed up once copied elsewhere;
- `origin_record`: ``provenance.json`` beside them holds the whole record (commit, dirty
  state, version, the controller, the trained and evaluated families, the env options).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

from mapf_common.provenance import provenance
from mapf_env.config import NavigationConfig

DEFAULT_SCENARIO = NavigationConfig().scenario
"""The family an evaluation plays when no scenario option is given ("open")."""


def _warn(message: str) -> None:
    print(f"mapf-eval: warning: {message}", file=sys.stderr)


def trained_scenario(controller: Any) -> str | None:
    """The scenario family a trained controller's run was trained on; None if untrained."""
    run_config = getattr(controller, "run_config", None)
    if run_config is None:
        return None
    return run_config.env_options.get("scenario", DEFAULT_SCENARIO)


def evaluation_options(controller: Any, options: dict[str, Any], spec: str,
                       warn: Callable[[str], None] = _warn) -> dict[str, Any]:
    """`options` with the trained family filled in when the user gave no scenario.

    An explicit ``scenario`` that differs from the trained one is kept, with one `warn`.
    """
    trained = trained_scenario(controller)
    if trained is None:
        return dict(options)
    if "scenario" not in options:
        return {**options, "scenario": trained} if trained != DEFAULT_SCENARIO else dict(options)
    if options["scenario"] != trained:
        warn(f"{spec} was trained on scenario {trained!r} and is evaluated on "
             f"{options['scenario']!r} (--env-option scenario={options['scenario']}); leave the "
             "option out to evaluate it on its own family")
    return dict(options)


def origin_columns(options: dict[str, Any], record: dict[str, Any] | None = None
                   ) -> dict[str, Any]:
    """``{"scenario": ..., "commit": ...}``: the columns added to every row and summary."""
    record = provenance() if record is None else record
    return {"scenario": options.get("scenario", DEFAULT_SCENARIO), "commit": record["commit"]}


def origin_record(controller: Any, spec: str, options: dict[str, Any],
                  record: dict[str, Any] | None = None) -> dict[str, Any]:
    """The content of ``provenance.json``: the code, the controller and the families."""
    record = provenance() if record is None else record
    return {**record, "controller": spec, "name": getattr(controller, "name", None),
            "trained_scenario": trained_scenario(controller),
            "scenario": options.get("scenario", DEFAULT_SCENARIO), "env_options": options}
