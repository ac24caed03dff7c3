"""Where the project's data live."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "assets"
SCENES = ASSETS / "scenes"
REFERENCE = ASSETS / "reference"
