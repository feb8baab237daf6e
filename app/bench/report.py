"""Benchmark reporting: summary statistics, Markdown tables, JSON files, machine facts, README regions."""

from __future__ import annotations

import json
import os
import platform
import re
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np


def summarize(values: Sequence[float]) -> dict[str, float | int | None]:
    """n, mean, median, 95th percentile and max of a sample (None when empty)."""
    array = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if array.size == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None, "max": None}
    return {
        "n": int(array.size),
        "mean": float(array.mean()),
        "median": float(np.median(array)),
        "p95": float(np.percentile(array, 95)),
        "max": float(array.max()),
    }


def fmt(value: Any, scale: float = 1.0, digits: int = 2) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value * scale:.{digits}f}"
    return str(value)


def table(title: str, headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A Markdown table (also readable in a terminal)."""
    cells = [[str(c) for c in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    lines = [f"### {title}", ""]
    lines.append("| " + " | ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)) + " |")
    lines.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for row in cells:
        lines.append("| " + " | ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) + " |")
    return "\n".join(lines) + "\n"


def machine_facts() -> dict[str, Any]:
    import cv2

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "when": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=_jsonable) + "\n")


def finish_run(out: Path, result: dict[str, Any], started: float) -> dict[str, Any]:
    """Stamp a benchmark's elapsed time (since ``started``, a ``perf_counter``), write its JSON, say where."""
    result["elapsed_s"] = time.perf_counter() - started
    write_json(out, result)
    print(f"wrote {out} ({result['elapsed_s']:.0f} s)")
    return result


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


# --- README rendering -----------------------------------------------------------------------------

#: where the benchmark results quoted in the README are committed
DEFAULT_RESULTS_DIR = Path(__file__).resolve().parents[2] / "docs" / "benchmarks"
DEFAULT_README = Path(__file__).resolve().parents[2] / "README.md"

_REGION = re.compile(
    r"(?P<start><!-- bench:(?P<name>[a-z0-9_-]+) (?P<file>[A-Za-z0-9_.-]+\.json)(?: (?P<section>[a-z_]+))? -->\n)"
    r"(?P<body>.*?)"
    r"(?P<end><!-- /bench:(?P=name) -->)",
    re.DOTALL,
)


def _renderers() -> dict[str, Callable[[dict[str, Any]], str]]:
    from app.bench import camera, http, navigation, pd, provision, stereo, stream

    return {
        "camera": camera.render,
        "camera.decode_rate": lambda r: camera.render_decode_rate(r["decode_rate"]),
        "camera.realistic": lambda r: camera.camera_realistic.render_realistic(r["realistic"]),
        "pd": pd.render,
        "navigation": navigation.render,
        "stream": stream.render,
        "provision": provision.render,
        "stereo": stereo.render,
        "http": http.render,
    }


def render_region(result: dict[str, Any], section: str | None) -> str:
    """The Markdown of one README region: a benchmark's tables (or one ``section``) from its JSON result.

    Table titles become level-4 headings (the README nests them under one heading per benchmark).
    """
    if section == "machine":
        return render_machine(result) + "\n"
    benchmark = str(result["benchmark"])
    key = benchmark if section is None else f"{benchmark}.{section}"
    renderer = _renderers().get(key)
    if renderer is None:
        raise ValueError(f"no renderer for benchmark {benchmark!r} section {section!r}")
    text = renderer(result)
    return re.sub(r"^### ", "#### ", text, flags=re.MULTILINE)


def render_machine(result: dict[str, Any]) -> str:
    """One line saying where and when a benchmark ran (from the facts its JSON recorded)."""
    m = result["machine"]
    return (
        f"Run {m['when'][:10]} on {m['cpu_count']} cores ({m['machine']}), Python {m['python']}, "
        f"numpy {m['numpy']}, OpenCV {m['opencv']}."
    )


def render_readme(readme: str, results_dir: Path) -> str:
    """The README with every ``<!-- bench:NAME FILE.json [SECTION] -->`` … ``<!-- /bench:NAME -->`` region
    re-rendered from ``results_dir/FILE.json``; text outside the regions is kept as it is."""

    def replace(match: re.Match[str]) -> str:
        path = results_dir / match["file"]
        result = json.loads(path.read_text())
        return match["start"] + "\n" + render_region(result, match["section"]) + "\n" + match["end"]

    return _REGION.sub(replace, readme)


def readme_regions(readme: str) -> list[str]:
    """Names of the benchmark regions in a README, in order."""
    return [m["name"] for m in _REGION.finditer(readme)]
