"""The one log format (issue 14): messages on stderr in one machine-readable line each,
results on stdout, levels from -q / -v."""

from __future__ import annotations

import logging
import re
import warnings

import pytest

from hulltrack.tools import logs


@pytest.fixture
def configured():
    yield logs.configure
    logs.configure(0)


def test_one_format_on_stderr_and_results_on_stdout(configured, capsys):
    configured(0)
    logging.getLogger("hulltrack.tools.commands").info("wrote capture %s", "caps/walk")
    logging.getLogger("hulltrack.tools.commands").debug("not shown at the default level")
    warnings.warn("a mocap defect", UserWarning, stacklevel=1)
    logs.result("caps/walk")
    out = capsys.readouterr()
    assert out.out == "caps/walk\n"
    first, second = out.err.splitlines()
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d INFO hulltrack\.tools\.commands: "
                        r"wrote capture caps/walk", first)
    assert re.match(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d WARNING py\.warnings: .*a mocap defect",
                    second)


@pytest.mark.parametrize("verbosity, shown", [(-1, {"WARNING"}), (0, {"INFO", "WARNING"}),
                                               (1, {"DEBUG", "INFO", "WARNING"})])
def test_quiet_and_verbose_levels(configured, capsys, verbosity, shown):
    configured(verbosity)
    log = logging.getLogger("hulltrack.x")
    for level in ("DEBUG", "INFO", "WARNING"):
        log.log(getattr(logging, level), level)
    got = {line.split(" ")[1] for line in capsys.readouterr().err.splitlines()}
    assert got == shown


def test_configure_twice_keeps_one_handler(configured, capsys):
    configured(0)
    configured(0)
    logging.getLogger("hulltrack.x").info("once")
    assert capsys.readouterr().err.count("once") == 1
