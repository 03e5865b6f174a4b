"""What a saved SB3 model is: a whole zip archive with SB3's members, checked before ``PPO.load`` (which
fails on a damaged one with whatever it meets first)."""

from __future__ import annotations

import zipfile
from pathlib import Path

from trolley_env.config import ConfigError

#: what every zip of SB3's ``save`` holds (its ``data`` JSON and the policy's weights)
SB3_MEMBERS = ("data", "policy.pth")


def check_sb3_archive(path: Path) -> None:
    """Refuse ``path`` unless it is a whole zip archive with SB3's members (:data:`SB3_MEMBERS`): a truncated
    file can still open as a zip, the one its ``policy.pth`` is (torch saves zips).

    Raises:
        ConfigError: naming what is missing or broken.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            names, broken = set(archive.namelist()), archive.testzip()
    except (OSError, zipfile.BadZipFile, EOFError) as err:
        raise ConfigError(f"{path}: not a whole zip archive ({err})") from None
    missing = [m for m in SB3_MEMBERS if m not in names]
    if missing or broken:
        raise ConfigError(f"{path}: not a whole SB3 model ({'no ' + ', '.join(missing) if missing else 'damaged ' + str(broken)})")
