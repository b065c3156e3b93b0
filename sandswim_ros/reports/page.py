"""Self-contained HTML pages: images and videos embedded as data URIs, videos encoded VP8/WebM
so a browser plays them, tables; and the JSON files written beside them."""
from __future__ import annotations

import base64
import html
import json
from pathlib import Path


def data_uri(path: Path) -> str:
    mime = {".png": "image/png", ".jpg": "image/jpeg", ".webm": "video/webm",
            ".mp4": "video/mp4"}[path.suffix.lower()]
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def img_tag(path: Path, alt: str) -> str:
    return (f'<figure><img src="{data_uri(path)}" alt="{html.escape(alt)}" '
            f'title="{html.escape(path.name)}"></figure>')


def video_tag(path: Path, caption: str) -> str:
    return (f'<figure><video controls muted loop autoplay playsinline width="480" '
            f'title="{html.escape(path.name)}" src="{data_uri(path)}"></video>'
            f'<figcaption>{html.escape(caption)}</figcaption></figure>')


def write_webm(path: Path, frames, fps: float) -> int:
    """Encode BGR frames (an iterable of HxWx3 uint8) as VP8 in WebM; returns the frame count."""
    import cv2

    writer = None
    n = 0
    for img in frames:
        if writer is None:
            h, w = img.shape[:2]
            writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"VP80"), fps, (w, h))
            if not writer.isOpened():
                raise RuntimeError("OpenCV cannot encode VP8/WebM here")
        writer.write(img)
        n += 1
    if writer is not None:
        writer.release()
    return n


def table(rows: list[list], header: list[str]) -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in r) + "</tr>"
                   for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def write_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=1, default=str))
