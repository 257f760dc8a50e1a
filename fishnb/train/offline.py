"""Run ultralytics offline: no weight, font or package downloads, settings kept out of the home folder.

Ultralytics reads its environment when it is first imported, so
:func:`configure` must run before that; ``fishnb.train`` calls it on import.
The dataset check looks for ``Arial.ttf`` in the config folder and downloads it
when missing: any TrueType font will do, so matplotlib's DejaVu Sans is put
there (and into the folder ultralytics already chose, if something imported
it first).
"""

import os
import shutil
import sys
from pathlib import Path

DEFAULT_CONFIG_DIR = Path.home() / ".cache" / "fishnb" / "ultralytics"


def configure(config_dir: str | Path | None = None) -> Path:
    """Set ultralytics' offline switches and config folder (``$YOLO_CONFIG_DIR`` wins), with a font in it."""
    config_dir = Path(os.environ.get("YOLO_CONFIG_DIR") or config_dir or DEFAULT_CONFIG_DIR)
    os.environ["YOLO_CONFIG_DIR"] = str(config_dir)
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ["YOLO_AUTOINSTALL"] = "false"
    os.environ.setdefault("YOLO_VERBOSE", "true")
    folders = [config_dir / "Ultralytics"]
    if "ultralytics.utils" in sys.modules:
        folders.append(Path(sys.modules["ultralytics.utils"].USER_CONFIG_DIR))
    for folder in folders:
        font = folder / "Arial.ttf"
        if not font.is_file():
            import matplotlib

            font.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf", font)
    return config_dir
