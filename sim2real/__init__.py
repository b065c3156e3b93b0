"""Sim-to-real diagnosis: compare recordings with the simulator, locate the mismatch, fit
candidate effects, select and explain (CONTRACT §8).

    from sim2real import Recording, diagnose, write_report
    dx = diagnose([Recording(...), ...])
    write_report(dx, "out/")        # report.json, details.json, report.html + PNGs
"""
from .candidates import (Candidate, CompositeCandidate, EffectCandidate, Fit,
                         JointOffsetCandidate, ParamSpec, Problem, default_library)
from .diagnose import Diagnosis, diagnose
from .locate import Location, compare_runs, locate
from .recording import Recording, RecordingError, from_run_data
from .replay import Replayer, residual
from .report import write_report

__all__ = ["Recording", "RecordingError", "from_run_data", "diagnose", "Diagnosis",
           "write_report", "Problem", "Replayer", "residual", "Candidate", "EffectCandidate",
           "JointOffsetCandidate", "CompositeCandidate", "ParamSpec", "Fit", "default_library",
           "compare_runs", "locate", "Location"]
