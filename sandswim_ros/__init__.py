"""The ROS 2 layer: topic contract, message conversion, bag IO, graph launcher and the CLI.

Core packages never import this one (enforced by import-linter, see pyproject.toml).
"""
