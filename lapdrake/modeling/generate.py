"""Regenerates the shipped models under models/: `python -m lapdrake.modeling.generate [ROOT]`."""

from __future__ import annotations

import sys
from pathlib import Path

from lapdrake.modeling import appendix, fr3, instruments


from lapdrake.resources import models_dir


def generate(root: Path | None = None) -> list[Path]:
    root = Path(root) if root else models_dir()
    written = []
    (root / "fr3").mkdir(parents=True, exist_ok=True)
    (root / "instruments").mkdir(parents=True, exist_ok=True)
    p = root / "fr3" / "fr3.sdf"
    p.write_text(fr3.fr3_sdf())
    written.append(p)
    for name, g in instruments.INSTRUMENTS.items():
        p = root / "instruments" / f"{name}.sdf"
        p.write_text(instruments.instrument_sdf(g))
        written.append(p)
    v, t = appendix.tube_tet_mesh(radius=0.004, length=0.05, rings=2, sectors=8, layers=7)
    written.append(appendix.write_vtk(root / "appendix" / "appendix_504.vtk", v, t))
    return written


if __name__ == "__main__":
    for path in generate(sys.argv[1] if len(sys.argv) > 1 else None):
        print(path)
