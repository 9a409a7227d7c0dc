"""Writing a run's files so that a full disk or a kill leaves each one whole or absent, and
saying when the disk is why a run failed."""

from __future__ import annotations

import errno
import os
from pathlib import Path

FULL_BELOW_BYTES = 1 << 20  # less free space than this on a run's disk: it is full


class Reserve:
    """Disk space set aside in a run's directory (a file of zeros) for the files that say
    how the run ended: on a full disk they are written once it is given back."""

    def __init__(self, directory: Path, size_bytes: int = 256 << 10):
        self.path = Path(directory) / ".reserve"
        try:
            with open(self.path, "wb") as f:
                f.write(bytes(size_bytes))
        except OSError:  # full already: nothing to give back later
            self.path.unlink(missing_ok=True)

    def release(self) -> bool:
        """Give the space back; whether there was any."""
        held = self.path.exists()
        self.path.unlink(missing_ok=True)
        return held


def write_atomic(path: Path, text: str, reserve: Reserve | None = None) -> None:
    """`text` into `path` whole, or not at all: written to a file beside it, then renamed
    over it (a rename within a directory is atomic), so a reader or a kill never sees half
    of it. On an error (ENOSPC) the partial file is removed, the old `path` stays as it was,
    and the error is raised. No fsync: what it guards against is a full disk and a killed
    process, not a lost machine (the world writes its summary this way every second)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        if reserve is not None and is_disk_full(err) and reserve.release():
            write_atomic(path, text)  # once more, in the space the reserve held
            return
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def is_disk_full(err: BaseException) -> bool:
    return isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT)


def disk_full_note(directory: Path, said: str = "") -> str | None:
    """Why a run's writes failed, if the disk is the cause: its directory's free space
    below FULL_BELOW_BYTES, or `said` (a process's last words) naming ENOSPC."""
    try:
        st = os.statvfs(directory)
        free = st.f_bavail * st.f_frsize
    except OSError:
        return None
    if free < FULL_BELOW_BYTES or "No space left on device" in said or "[Errno 28]" in said:
        return f"no space left on the disk of {directory} ({free} bytes free)"
    return None
