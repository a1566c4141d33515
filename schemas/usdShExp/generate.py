"""Regenerate the schema plugin's resources from ``schema.usda``.

    python schemas/usdShExp/generate.py [OUTDIR]

OUTDIR defaults to ``plugins/usdShExp/resources``.  Runs usd-core's
``usdGenSchema`` on ``schema.usda`` (beside this file) in an empty temporary
folder, so no earlier ``plugInfo.json`` is merged into the result, then fills
the three placeholders that OpenUSD's CMake build fills when it installs a
plugin's ``plugInfo.json``, with the values usd-core's own schema plugins
carry: ``Root`` ``..``, ``ResourcePath`` ``resources`` and ``LibraryPath``
empty (a codeless schema has no library).  Nothing else is touched.  The
files are moved into OUTDIR atomically.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCHEMA = HERE / "schema.usda"
DEFAULT_OUT = HERE.parent.parent / "plugins" / "usdShExp" / "resources"
OUTPUTS = ("plugInfo.json", "generatedSchema.usda")
#: What OpenUSD's build substitutes into every plugInfo.json it installs.
PLUG_INFO_VALUES = {
    "@PLUG_INFO_ROOT@": "..",
    "@PLUG_INFO_RESOURCE_PATH@": "resources",
    "@PLUG_INFO_LIBRARY_PATH@": "",
}


def generate(out_dir: Path) -> list[Path]:
    """Write ``plugInfo.json`` and ``generatedSchema.usda`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    with tempfile.TemporaryDirectory(dir=out_dir, prefix=".gen-") as tmp:
        run = subprocess.run(
            [sys.executable, "-m", "pxr.Usd.usdGenSchema", "--quiet", str(SCHEMA), tmp],
            env=env,
            capture_output=True,
            text=True,
        )
        if run.returncode != 0:  # its "missing __init__.py" warnings are noise for a codeless schema
            raise RuntimeError(f"usdGenSchema failed on {SCHEMA}:\n{run.stdout}{run.stderr}")
        info = Path(tmp, "plugInfo.json")
        text = info.read_text()
        for placeholder, value in PLUG_INFO_VALUES.items():
            if placeholder not in text:
                raise RuntimeError(f"usdGenSchema's plugInfo.json no longer has {placeholder}; update {__file__}")
            text = text.replace(placeholder, value)
        info.write_text(text)
        written = []
        for name in OUTPUTS:
            os.replace(Path(tmp, name), out_dir / name)
            written.append(out_dir / name)
    return written


if __name__ == "__main__":
    for path in generate(Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_OUT):
        print(f"wrote {path}")
