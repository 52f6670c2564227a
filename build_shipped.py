"""Build hook (pyproject.toml [tool.setuptools.cmdclass]): the wheel carries what `edge-run` reads at run time.

models/ and data/ stay where they are in the checkout (every tool and document names them there); the
build copies the files below into the wheel at edge/_shipped/<folder>/, where edge.paths finds them when
the package is installed from a wheel. An editable install copies nothing: edge.paths reads the checkout.

    models/   every int8 model file (*.sgm, about 2.4 MB) and its README
    data/     the raw BIWI/UCY scenes `edge-run --sim` replays (edge.replay.ethucy.RAW_SCENES, about 6.5 MB)
              with README.md, FORMAT.md and PROVENANCE.md (sources, licences, checksums); not the
              Social-GAN splits/ (14 MB), which only training and evaluation read

Not part of the package itself; MANIFEST.in puts it and the same files into an sdist.
"""

from __future__ import annotations

import os
from pathlib import Path

from setuptools.command.build_py import build_py as _build_py

ROOT = Path(__file__).resolve().parent
TARGET = ("edge", "_shipped")  # inside the wheel; edge/paths.py SHIPPED_DIR
SHIPPED: dict[str, tuple[str, ...]] = {
    "models": ("README.md", "**/*.sgm"),
    "data": ("README.md", "FORMAT.md", "PROVENANCE.md", "biwi/*/*", "ucy/*/*"),
}


def shipped_files(root: Path = ROOT) -> list[tuple[str, Path]]:
    """(path inside edge/_shipped/, source file) for every file the wheel carries, sorted."""
    out = []
    for folder, patterns in SHIPPED.items():
        base = root / folder
        found = {p for pattern in patterns for p in base.glob(pattern) if p.is_file()}
        if not found:
            raise FileNotFoundError(f"{base}: nothing to ship (is the checkout complete?)")
        out += [(f"{folder}/{p.relative_to(base).as_posix()}", p) for p in found]
    return sorted(out)


class build_py(_build_py):
    """setuptools' build_py, plus the shipped models/ and data/ files under edge/_shipped/."""

    def _shipped_outputs(self) -> list[tuple[str, str]]:
        return [(os.path.join(self.build_lib, *TARGET, *rel.split("/")), str(src)) for rel, src in shipped_files()]

    def run(self) -> None:
        super().run()
        if self.editable_mode:  # an editable install reads the checkout's folders
            return
        for target, source in self._shipped_outputs():
            self.mkpath(os.path.dirname(target))
            self.copy_file(source, target)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = super().get_outputs(include_bytecode)
        if self.editable_mode:
            return outputs
        return outputs + [target for target, _ in self._shipped_outputs()]
