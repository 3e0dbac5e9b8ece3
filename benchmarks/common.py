"""What every benchmark script shares: the machine line, tables, RESULTS.md, compile times."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["append_results", "compile_times", "machine", "markdown_table", "save_figure"]


def machine(note: str = "") -> str:
    """Cores, CPU model, Python and numba versions and threads, for RESULTS.md [text]."""
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba

    text = (
        f"{os.cpu_count()} CPUs (nproc), {model}; Python {platform.python_version()}, "
        f"numba {numba.__version__}, {numba.get_num_threads()} threads"
    )
    return f"{text}; {note}" if note else text


def markdown_table(rows: list[dict]) -> str:
    """Rows of equal keys as a Markdown table; floats to four significant digits."""
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for row in rows:
        cells = [f"{v:.4g}" if isinstance(v, float) else str(v) for v in row.values()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def save_figure(figure, path: Path, note: str, fontsize: float = 6) -> None:
    """Write a matplotlib figure with its footer (machine, date, repeats: ``note``) and close it."""
    import matplotlib.pyplot as plt

    figure.text(0.01, 0.005, note, fontsize=fontsize)
    figure.tight_layout(rect=(0, 0.03, 1, 1))
    figure.savefig(path, dpi=110)
    plt.close(figure)


RESULTS = Path(__file__).resolve().parent / "RESULTS.md"


def append_results(lines: list[str]) -> None:
    """Append a section (its lines) to benchmarks/RESULTS.md."""
    with open(RESULTS, "a", encoding="utf-8") as file:
        file.write("\n".join(lines))
    print(f"appended to {RESULTS}")


def compile_times(script: str) -> tuple[float, float]:
    """(cold compile, cache load) [s] of a script's kernels, from two child processes that
    share an empty numba cache; each runs ``script --probe-compile`` and prints a JSON line
    whose ``first`` is the time of its first calls."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        runs = []
        for _ in range(2):
            out = subprocess.run(
                [sys.executable, script, "--probe-compile"],
                env=env,
                capture_output=True,
                text=True,
                check=True,
            )
            runs.append(json.loads(out.stdout.strip().splitlines()[-1])["first"])
    return runs[0], runs[1]
