"""Argument helpers shared by the subcommands: typed, range-checked values with units."""
from __future__ import annotations

import argparse
import math

from sandswim_core.config import RunConfig, load_config


def finite_float(text: str) -> float:
    """argparse type: a finite float (NaN and inf are refused with a clear message)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def float_list(text: str) -> list[float]:
    """argparse type: comma-separated finite floats, e.g. ``0.25,0.5,1``."""
    return [finite_float(t) for t in text.split(",") if t.strip()]


def add_config_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="RUN.yaml", default=None,
                        help="run configuration (CONTRACT §5); default: the embedded seed robot")


def config_from_args(args: argparse.Namespace) -> RunConfig:
    return load_config(getattr(args, "config", None))


def add_default_dds_arg(parser: argparse.ArgumentParser) -> None:
    """``--default-dds``: opt out of the large-sample Fast DDS profile (record, play)."""
    parser.add_argument("--default-dds", action="store_true",
                        help="keep Fast DDS's built-in transports (default: a profile with 64 MB "
                             "shared-memory segments so camera images are not fragmented; skipped "
                             "when FASTRTPS_DEFAULT_PROFILES_FILE is set)")
