"""The parts of ``sandswim demo`` beyond the frequency sweep: a hardware-in-the-loop run of the
whole graph and a sim-to-real diagnosis, each with its section of the report (the page's
images and videos: :mod:`.page`).
"""
from __future__ import annotations

import html
import os
import re
import subprocess
import sys
import time
from pathlib import Path

from .page import img_tag, video_tag, write_webm

#: The effect the "real" runs of the demo's diagnosis carry. The report names it only after the
#: diagnosis has been made, beside what the diagnosis found.
HIDDEN_EFFECT = "servo_speed_limit=4.6"
#: Rate of the report's videos (frames/s): every n-th camera frame, to keep the page small.
VIDEO_FPS = 25


# --------------------------------------------------------------------------------------------
# Hardware in the loop: the whole graph through the serial bytes and the emulator
# --------------------------------------------------------------------------------------------
def hil_run(out: Path, cfg, duration: float, image_size: tuple[int, int] = (480, 270)) -> dict:
    """Run ``sandswim run --robot sim`` (controller -> bridge -> serial bytes on a pty ->
    emulated microcontroller -> simulated robot -> rendered camera -> tracker -> recorder) for
    ``duration`` s; from its bag, write the camera video and the live tracker's overlay."""
    import numpy as np

    from sandswim_ros.bag import BagReader
    from sandswim_ros.msgconv import image_array
    from sim_node.render import Camera
    from tracking.calibration import load_calibration

    out.mkdir(parents=True, exist_ok=True)
    bag, logs = out / "run.mcap", out / "logs"
    bag.unlink(missing_ok=True)
    cfg_path = out / "run.yaml"
    cfg_path.write_text(cfg.to_yaml())
    exe = str(Path(sys.executable).with_name("sandswim"))
    t0 = time.perf_counter()
    proc = subprocess.run([exe, "run", "--robot", "sim", "--config", str(cfg_path), "--duration",
                           f"{duration:g}", "--record", str(bag), "--image-size",
                           f"{image_size[0]}x{image_size[1]}", "--log-dir", str(logs)],
                          capture_output=True, text=True, env=dict(os.environ))
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"sandswim run failed ({proc.returncode}):\n{proc.stdout}{proc.stderr}")
    # the rendered camera's calibration (the file the graph's tracker used)
    calib_path = Camera.default_for(cfg, width=image_size[0], height=image_size[1]) \
        .write_calibration(out / "calibration.yaml", cfg.robot.mast_height)
    calib = load_calibration(calib_path)
    reader = BagReader(bag)
    counts = {t: c for t, (_, c) in reader.topics().items()}
    track = {}
    for name in ("head", "tail"):
        track[name] = {(m.header.stamp.sec, m.header.stamp.nanosec): (m.point.x, m.point.y)
                       for _, m, _ in reader.messages([f"/tracking/{name}"])}
    cam_fps = float(cfg.camera.fps)
    step = max(1, int(round(cam_fps / VIDEO_FPS)))
    images = [(m.header.stamp.sec, m.header.stamp.nanosec, m)
              for k, (_, m, _) in enumerate(reader.messages(["/camera/image_raw"])) if k % step == 0]

    def plain():
        for _, _, m in images:
            yield image_array(m)

    def overlay():
        import cv2

        trail: dict[str, list] = {"head": [], "tail": []}
        for sec, ns, m in images:
            img = image_array(m).copy()
            for name, colour in (("head", (0, 0, 255)), ("tail", (255, 128, 0))):
                xy = track[name].get((sec, ns))
                if xy is None:
                    continue
                uv = calib.world_to_image(np.array([xy]))[0]
                trail[name].append(tuple(int(round(v)) for v in uv))
                cv2.circle(img, trail[name][-1], 9, colour, 2)
            for name, colour in (("head", (0, 0, 255)), ("tail", (255, 128, 0))):
                if len(trail[name]) > 1:
                    cv2.polylines(img, [np.array(trail[name][-60:], np.int32)], False, colour, 1)
            cv2.putText(img, "live tracker: head (red), tail (blue)", (8, 18),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
            yield img

    n_video = write_webm(out / "camera.webm", plain(), cam_fps / step)
    write_webm(out / "overlay.webm", overlay(), cam_fps / step)
    sim_log = (logs / "sim_robot.log").read_text(errors="replace")
    wall_msg = re.search(r"the robot reached the container's \w+ wall[^\n]*", sim_log)
    body = np.array([[m.pose.position.x, m.pose.position.y]
                     for _, m, _ in reader.messages(["/sim/body_pose"])])
    head_pts = np.array(list(track["head"].values())) if track["head"] else np.zeros((0, 2))
    return {
        "wall_s": wall, "duration_s": duration, "counts": counts, "video_frames": n_video,
        "video_fps": cam_fps / step, "stdout": proc.stdout.strip().splitlines(),
        "watchdog_trips": sim_log.count("watchdog tripped"),
        "wall_stop": wall_msg.group(0) if wall_msg else "",
        "body_x": (float(body[0, 0]), float(body[-1, 0])) if body.size else None,
        "tracked_head_x": (float(head_pts[0, 0]), float(head_pts[-1, 0])) if head_pts.size
        else None,
    }


def hil_section(res: dict, out: Path) -> str:
    c = res["counts"]
    rows = "".join(f"<tr><td>{html.escape(t)}</td><td>{n}</td></tr>" for t, n in sorted(c.items()))
    lines = html.escape("\n".join(res["stdout"]))
    bx = res["body_x"]
    moved = f"the body swam from x = {bx[0]:.2f} m to {bx[1]:.2f} m" if bx else "no body pose"
    return f"""<h2>2. Hardware in the loop: the whole graph, through the serial bytes</h2>
<p><code>sandswim run --robot sim --duration {res['duration_s']:g} --record</code>: the controller's
20 ms frames go through the servo bridge as the bytes of the serial protocol, over a
pseudo-terminal, to the emulated microcontroller (the firmware's state machine, in its own
process); the pulses its counters produce drive the simulated servos and robot; the rendered
overhead camera feeds the live tracker; the recorder writes every topic. Each node reported
ready before the wave began (launcher output below). {html.escape(moved)};
{html.escape(res['wall_stop'] or 'the run ended before the robot reached a wall')}.
Microcontroller watchdog trips: {res['watchdog_trips']}. Wall time {res['wall_s']:.0f} s.</p>
{video_tag(out / 'camera.webm', f"rendered overhead camera (every {int(round(100 / res['video_fps']))}th frame, {res['video_fps']:g} frames/s)")}
{video_tag(out / 'overlay.webm', 'the live tracker’s head and tail positions drawn on the same frames')}
<h3>Recorded messages</h3><table><tr><th>topic</th><th>messages</th></tr>{rows}</table>
<h3>Launcher</h3><pre>{lines}</pre>"""


# --------------------------------------------------------------------------------------------
# Sim-to-real diagnosis of "real" runs with a concealed effect
# --------------------------------------------------------------------------------------------
def diagnosis_part(out: Path, frequencies, cycles: int, hidden: str = HIDDEN_EFFECT) -> dict:
    """Make "real" runs carrying ``hidden`` (tracking noise 0.5 mm) and diagnose them with the
    public API (:func:`sim2real.diagnose`); writes the diagnosis report into ``out``."""
    from sim2real import diagnose, write_report
    from sim2real.synthetic import make_recordings
    from sim_node.effects import parse_effects

    t0 = time.perf_counter()
    recs = make_recordings(list(frequencies), cycles, parse_effects(hidden), noise=0.0005,
                           seed=5)
    dx = diagnose(recs)
    paths = write_report(dx, out)
    rep = dx.report_dict()
    runs = [{"run": b.run, "frequency": b.frequency, "rms_before_mm": b.rms * 1000,
             "rms_after_mm": a.rms * 1000, "noise_mm": b.sigma * 1000}
            for b, a in zip(dx.before, dx.after)]
    return {"report": rep, "runs": runs, "paths": {k: str(v) for k, v in paths.items()},
            "hidden": hidden, "wall_s": time.perf_counter() - t0,
            "plots": sorted(p.name for p in Path(out).glob("*.png"))}


def diagnosis_section(res: dict, out: Path) -> str:
    rep = res["report"]
    sel = rep["selected"]
    found = ", ".join(f"{s['effect']} ({', '.join(f'{k} = {v:.3g}' for k, v in s['parameters'].items())}; "
                      f"95 % interval {', '.join(f'{k} {lo:.3g}-{hi:.3g}' for k, (lo, hi) in s.get('ci', {}).items())})"
                      for s in sel) or "no effect selected"
    rows = "".join(f"<tr><td>{html.escape(r['run'])}</td><td>{r['frequency']:g}</td>"
                   f"<td>{r['noise_mm']:.2f}</td><td>{r['rms_before_mm']:.2f}</td>"
                   f"<td>{r['rms_after_mm']:.2f}</td></tr>" for r in res["runs"])
    cands = "".join(f"<tr><td>{html.escape(c['effect'])}</td><td>{c['heldout_error_before'] * 1000:.2f}</td>"
                    f"<td>{c['heldout_error_after'] * 1000:.2f}</td><td>{c['bic_delta']:.0f}</td></tr>"
                    for c in rep["candidates"][:6])
    name, _, value = res["hidden"].partition("=")
    verdict = "correct" if any(s["effect"] == name for s in sel) else "NOT the hidden effect"
    imgs = "".join(img_tag(out / p, p) for p in res["plots"])
    return f"""<h2>3. Sim-to-real diagnosis of "real" runs</h2>
<p>{len(res['runs'])} runs of the robot (tracked markers, 0.5 mm noise) were made with a
physical effect that the nominal model leaves out, and diagnosed with
<code>sim2real.diagnose</code> against the nominal model (wall time {res['wall_s']:.0f} s).</p>
<p><b>Diagnosis:</b> {html.escape(found)}.</p>
<p>{html.escape(rep['explanation'])}</p>
<h3>The fit improves (marker residuals, mm)</h3>
<table><tr><th>run</th><th>f (Hz)</th><th>tracking noise</th><th>nominal model</th>
<th>with the selected effect</th></tr>{rows}</table>
<h3>Candidates by held-out error (mm)</h3>
<table><tr><th>effect</th><th>held-out before</th><th>held-out after</th><th>BIC change</th></tr>{cands}</table>
<p><b>The concealed effect</b>, named only now: <code>{html.escape(name)}</code> with value
{html.escape(value)}; the diagnosis is {verdict}.</p>
{imgs}"""
