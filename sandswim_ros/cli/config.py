"""``sandswim config``: show or check a run configuration."""
from __future__ import annotations

from sandswim_core.config import DEFAULT_CONFIG_YAML, available_presets, load_config


def register(sub) -> None:
    p = sub.add_parser("config", help="show the default run configuration or validate a file",
                       description="Validate a run configuration (CONTRACT §5) or print the "
                                   "embedded default. A misspelt key is refused, naming the closest "
                                   "valid one; annotations go under `extra:` or in keys starting "
                                   "with `x-`.")
    p.add_argument("file", nargs="?", help="YAML file to validate (prints the merged result)")
    p.add_argument("--show-default", action="store_true", help="print the embedded default")
    p.add_argument("--presets", action="store_true", help="list the medium presets")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.presets:
        print("\n".join(available_presets()))
        return 0
    if args.show_default or not args.file:
        print(DEFAULT_CONFIG_YAML, end="")
        return 0
    cfg = load_config(args.file)
    print(cfg.to_yaml(), end="")
    return 0
