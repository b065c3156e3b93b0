"""Sim-to-real diagnosis: compare recordings with the simulator, locate the mismatch, fit
candidate effects, select and explain (CONTRACT §8).

    from sim2real import Recording, diagnose, write_report
    dx = diagnose([Recording(...), ...])
    write_report(dx, "out/")        # report.json, details.json, report.html + PNGs
"""
from .candidates import Candidate, CompositeCandidate, EffectCandidate, JointCandidate
from .coords import ParamSpec
from .diagnose import Diagnosis, diagnose
from .library import default_library
from .locate import Location, compare_runs, locate
from .problem import Problem
from .recording import Recording, RecordingError, from_run_data
from .replay import Replayer, residual
from .report import write_report
from .search import Fit

__all__ = ["Recording", "RecordingError", "from_run_data", "diagnose", "Diagnosis",
           "write_report", "Problem", "Replayer", "residual", "Candidate", "EffectCandidate",
           "JointCandidate", "CompositeCandidate", "ParamSpec", "Fit", "default_library",
           "compare_runs", "locate", "Location"]
