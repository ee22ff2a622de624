"""What the benchmark scripts share."""


def print_table(title: str, header: list[str], rows: list[list]) -> None:
    """A plain-text table with a title line, columns padded to their widest cell."""
    print(f"\n{title}")
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    print("  ".join(str(h).ljust(w) for h, w in zip(header, widths)))
    print("  ".join("-" * w for w in widths))
    for row in rows:
        print("  ".join(str(c).ljust(w) for c, w in zip(row, widths)))
