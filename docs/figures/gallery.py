"""Rebuilds the figures gallery beside this file (``docs/figures/README.md``): the PNGs of a
full ``mpq reproduce``'s report, each stored as a 256-colour PNG so that the gallery stays
under 2 MB, and its index, ``README.md``, with each figure's one-sentence caption.

    mpq reproduce --out results/full          # about 5 minutes on 2 cores
    python docs/figures/gallery.py results/full/report
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from PIL import Image

HERE = Path(__file__).parent
LIMIT = 2_000_000
"""The gallery's size cap in bytes (it lives in the repository)."""
KEEP = ("partition_seller.png",)
"""Files of this folder the gallery does not make (the README's rendered partition)."""


def captions(report_md: Path) -> dict[str, tuple[str, str]]:
    """``{figure name: (title, caption)}`` from a report's REPORT.md."""
    out: dict[str, tuple[str, str]] = {}
    text = report_md.read_text()
    for m in re.finditer(r"^### (.+)\n\n!\[[^\]]*\]\(figures/([^)]+)\.png\)\n\n(.+?) Files:",
                         text, flags=re.M):
        out[m.group(2)] = (m.group(1), m.group(3).strip())
    return out


def main(report: Path) -> int:
    figures = report / "figures"
    pngs = sorted(figures.glob("*.png"))
    if not pngs:
        sys.stderr.write(f"gallery: no PNG under {figures}\n")
        return 2
    for old in HERE.glob("*.png"):
        if old.name not in KEEP:
            old.unlink()
    for png in pngs:
        with Image.open(png) as im:
            small = im.convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT)
            small.save(HERE / png.name, optimize=True)
    notes = captions(report / "REPORT.md")
    lines = ["# Figures gallery", "",
             "The figures of a full `mpq reproduce` on two cores, as `mpq report` draws them "
             "(stored here with 256 colours; the report's own PNGs, SVGs and CSVs are "
             "full-colour). Rebuilt by `python docs/figures/gallery.py <reproduce>/report`.",
             ""]
    for png in pngs:
        title, caption = notes.get(png.stem, (png.stem, ""))
        lines += [f"## {title}", "", f"![{title}]({png.name})", "", caption, ""]
    (HERE / "README.md").write_text("\n".join(lines).rstrip() + "\n")
    total = sum(p.stat().st_size for p in HERE.glob("*.png"))
    print(f"gallery: {len(pngs)} figures, {total / 1e6:.2f} MB of PNG")
    return 0 if total < LIMIT else 1


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.stderr.write("usage: python docs/figures/gallery.py REPORT_DIR\n")
        sys.exit(2)
    sys.exit(main(Path(sys.argv[1])))
