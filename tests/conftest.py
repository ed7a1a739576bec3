"""Shared test helpers. ``needs(tool)`` skips a test on a machine without a system tool,
naming it and its Debian package; with ``DRAKE_LMPC_REQUIRE_TOOLS=1`` (``.ci/run`` sets
it, after installing them) a missing tool fails the test instead, so CI runs everything."""

import os
import shutil

import pytest

TOOLS = {"dot": "graphviz", "chromium": "chromium"}


def have(tool: str) -> bool:
    return shutil.which(tool) is not None


def needs(tool: str):
    """A ``pytest.mark`` for a test that runs ``tool`` (a key of :data:`TOOLS`)."""
    missing = not have(tool)
    why = f"{tool} is not on PATH (Debian/Ubuntu: apt-get install {TOOLS[tool]})"
    if missing and os.environ.get("DRAKE_LMPC_REQUIRE_TOOLS") == "1":
        return pytest.mark.usefixtures("_tools_required")
    return pytest.mark.skipif(missing, reason=why)


@pytest.fixture
def _tools_required():
    missing = [t for t in TOOLS if not have(t)]
    pytest.fail(f"DRAKE_LMPC_REQUIRE_TOOLS=1 but not on PATH: {', '.join(missing)}")
