"""The benchmark's figures in a Rerun recording."""

from __future__ import annotations

from pathlib import Path

import rerun as rr


def record_bench(rows: list, path: Path) -> None:
    """The benchmark's figures (:class:`sketchex.tools.rows.Row`) in a Rerun recording (one scalar series per knob)."""
    rec = rr.RecordingStream("sketchex-bench", recording_id="sketchex-bench")
    rec.set_log_time_enabled(False)
    rec.save(str(path))
    try:
        lines = ["| section | setting | seconds | error |", "|---|---|---|---|"]
        for i, r in enumerate(rows):
            rec.set_time("row", sequence=i)
            if r.seconds is not None:
                rec.log(f"bench/{r.section}/{r.knob}/seconds", rr.Scalars(float(r.seconds)))
            if r.error is not None:
                rec.log(f"bench/{r.section}/{r.knob}/error", rr.Scalars(float(r.error)))
            lines.append(f"| {r.section} | {r.setting} | {'' if r.seconds is None else r.seconds} | {'' if r.error is None else r.error} |")
        rec.log("bench/table", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)
    finally:
        rec.disconnect()
