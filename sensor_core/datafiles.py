"""Reading the JSON data files of resources/ (coupling matrix, calibration): one error message style."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path


def read_json(path: str | Path | None, resource_name: str, what: str) -> tuple[object, str]:
    """(parsed JSON, a name for messages) from `path`, or from resources/<resource_name> if None.

    Any problem raises one ValueError that names the file and says what is wrong with it.
    """
    where = str(path) if path is not None else f"resources/{resource_name}"
    try:
        if path is None:
            text = resources.files("resources").joinpath(resource_name).read_text()
        else:
            text = Path(path).read_text()
        return json.loads(text), where
    except FileNotFoundError:
        raise ValueError(f"{what} file {where}: does not exist") from None
    except OSError as exc:
        raise ValueError(f"{what} file {where}: cannot be read ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} file {where}: not valid JSON ({exc})") from None
