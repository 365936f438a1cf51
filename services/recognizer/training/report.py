"""Console summaries (rich tables) of training and evaluation results."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table


def _pct(v: float) -> str:
    return "-" if v != v else f"{100 * v:.1f}"


def window_table(title: str, m: dict[str, Any]) -> Table:
    t = Table(title=title)
    t.add_column("windows", justify="right")
    t.add_column("all %", justify="right")
    for c in m["classes"]:
        t.add_column(f"{c} %", justify="right")
    t.add_row(str(m["n_windows"]), _pct(m["accuracy"]), *(_pct(m["per_class"][c]) for c in m["classes"]))
    return t


def scripted_table(s: dict[str, Any]) -> Table:
    t = Table(title=f"scripted sessions ({s['n_sessions']}), causal per-frame")
    for col in (
        "frame acc %",
        "idle->idle %",
        "steady idle %",
        "F1@10",
        "F1@25",
        "F1@50",
        "onset delay s (med/p90)",
        "missed",
    ):
        t.add_column(col, justify="right")
    f1 = s["f1"]
    d = s["onset_delay_s"]
    t.add_row(
        _pct(s["frame_accuracy"]),
        _pct(s["idle_as_idle"]),
        _pct(s["idle_as_idle_steady"]),
        f"{f1['F1@10']:.3f}",
        f"{f1['F1@25']:.3f}",
        f"{f1['F1@50']:.3f}",
        f"{d['median']:.2f} / {d['p90']:.2f}",
        str(d["missed"]),
    )
    return t


def print_train_summary(metrics: dict[str, Any], out: Path) -> None:
    con = Console()
    t = Table(
        title=f"S-ST-GCN N_w={metrics['window']}: {metrics['stop_reason']}, best epoch {metrics['best_epoch']}, "
        f"{metrics['train_time_s'] / 60:.1f} min"
    )
    for col in ("N_s", "train %", "valid %", "test %"):
        t.add_column(col, justify="right")
    t.add_row(
        str(metrics["n_s"]),
        _pct(metrics["train_accuracy"]),
        _pct(metrics["valid_accuracy"]),
        _pct(metrics["test"]["accuracy"]),
    )
    con.print(t)
    con.print(window_table("test windows", metrics["test"]))
    if "scripted" in metrics:
        con.print(scripted_table(metrics["scripted"]))
    written = [
        n for n in ("checkpoint.pt", "metrics.json", "confusion.png", "curves.png") if (out / n).is_file()
    ]
    con.print(f"wrote {out}/{', '.join(written)}")  # what is there (no curves without a history)


def print_eval(result: dict[str, Any]) -> None:
    con = Console()
    con.print(f"checkpoint {result['checkpoint']} on {result['data']} ({result['n_sessions']} sessions)")
    con.print(window_table("windows", result))
    conf = Table(title="confusion (rows truth, columns predicted)")
    conf.add_column("")
    for c in result["classes"]:
        conf.add_column(c, justify="right")
    for c, row in zip(result["classes"], result["confusion"], strict=True):
        conf.add_row(c, *map(str, row))
    con.print(conf)
    if "scripted" in result:
        con.print(scripted_table(result["scripted"]))
