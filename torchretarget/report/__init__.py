"""The run report: ``report.html`` in every run folder, and an index page comparing runs.

:func:`write_report` builds a run's page from its folder, :func:`write_index` compares several;
:func:`report_before_marker` is the pipelines' hook, called just before ``run.json`` is written
(see :mod:`torchretarget.pipelines`). Layout and choices: docs/report.md.
"""
from __future__ import annotations

import pathlib
from typing import Mapping

from ..core.errors import warn
from .page import (REPORT_NAME, environment_versions, finished_run, folder_outputs, key_metric_values, write_index,
                   write_report)

__all__ = ["REPORT_NAME", "environment_versions", "finished_run", "key_metric_values", "report_before_marker",
           "write_index", "write_report"]


def report_before_marker(folder, record: Mapping) -> dict:
    """``record`` (run.json's content) with the versions and outputs added, after writing ``report.html``.

    The page is written before ``run.json``, so a finished run always has its report. If the page
    fails, the run's results are kept: the failure becomes a warning in ``run.json`` (and on
    stderr) and ``torchretarget report RUN`` can write the page later; it never fails the run.
    """
    folder = pathlib.Path(folder)
    record = {**record, "versions": environment_versions(), "outputs": folder_outputs(folder)}
    try:
        write_report(folder, record)
    except Exception as exc:  # noqa: BLE001 -- a page must not cost the run its results
        message = (f"{REPORT_NAME} not written ({type(exc).__name__}: {exc}); the results are complete, "
                   f"`torchretarget report RUN` writes the page")
        warn(message)
        record["warnings"] = list(record.get("warnings") or []) + [message]
    return record
