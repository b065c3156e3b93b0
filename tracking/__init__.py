"""Overhead video tracking of the mast markers (head on S1, tail on S7).

Stages (trackpy-style modules): :mod:`.calibration` (CONTRACT §7 file, homography,
undistortion, parallax), :mod:`.video` (frames with real presentation timestamps),
:mod:`.preprocess` (band-pass at the marker scale), :mod:`.locate` (candidates with sub-pixel
centres and scores), :mod:`.refine` (centroid), :mod:`.link` (identity, prediction, gaps,
status), :mod:`.motion` (speed over whole cycles, amplitudes, eta), :mod:`.pipeline`
(``track_video`` and the CSV/JSON/overlay/PNG writers), :mod:`.artificial` (synthetic videos
with known truth), and :mod:`.node` (the ROS adapter). See docs/tracking.md.

    from tracking.calibration import load_calibration
    from tracking.pipeline import track_video, write_outputs
    result = track_video("run.mp4", load_calibration("calib.yaml"), cfg)
    write_outputs(result, "out/")
"""
import sandswim_core  # noqa: F401,E402 - sets the numba cache directory before numba loads

