"""Firmware tests: build once per session (avr-gcc + libsimavr), skip visibly if the tools are missing."""
from __future__ import annotations

import pytest

import fw_hil


@pytest.fixture(scope="session")
def firmware(tmp_path_factory) -> fw_hil.Build:
    missing = fw_hil.missing_tools()
    if missing:
        pytest.skip("firmware HIL test needs " + ", ".join(missing)
                    + "; install them with .ci/apt-deps (apt-get install gcc-avr avr-libc "
                      "simavr libsimavr-dev libelf-dev)")
    return fw_hil.build(tmp_path_factory.mktemp("firmware-build"))
