"""What the benchmark scripts share."""

import json
import os
from pathlib import Path


def print_table(title: str, header: list[str], rows: list[list]) -> None:
    """A plain-text table with a title line, columns padded to their widest cell."""
    print(f"\n{title}")
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    print("  ".join(str(h).ljust(w) for h, w in zip(header, widths)))
    print("  ".join("-" * w for w in widths))
    for row in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(row, widths)))


def write_results(out: dict, path: Path) -> None:
    """Close a benchmark: the load average at the end into ``out["machine"]``, both load
    averages printed (the numbers above are only as good as the machine was quiet), ``out``
    written to ``path`` as JSON."""
    out["machine"]["load_average_end"] = list(os.getloadavg())
    print(f"\nload average: start {out['machine']['load_average_start']}, "
          f"end {out['machine']['load_average_end']}")
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")
