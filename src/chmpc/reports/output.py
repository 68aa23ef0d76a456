"""Opening output files without following a symbolic link planted where a file is written."""

from __future__ import annotations

import errno
import os
from pathlib import Path

__all__ = ["open_output", "save_clean", "write_text"]

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


def open_output(path: Path, binary: bool = False, newline: str | None = None):
    """Open ``path`` for writing, refusing a symbolic link there (never writes through one).

    A link planted in an output folder (``out/result.json -> /elsewhere``) would otherwise make
    chmpc write outside the folder.  The file is opened with ``O_NOFOLLOW`` (and checked with
    ``is_symlink`` where the platform has no such flag).

    Raises
    ------
    ConfigurationError
        When ``path`` is a symbolic link, naming it.
    """
    path = Path(path)
    if path.is_symlink():
        raise _link_error(path)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | _NOFOLLOW, 0o666)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise _link_error(path) from None
        raise
    if binary:
        return os.fdopen(fd, "wb")
    return os.fdopen(fd, "w", encoding="utf-8", newline=newline)


def _link_error(path: Path):
    from chmpc.errors import ConfigurationError

    return ConfigurationError(
        f"{path}: is a symbolic link; chmpc does not write through links (it could point"
        " outside the output folder): remove it or choose another output folder"
    )


def write_text(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` (UTF-8) through :func:`open_output`; return the path."""
    with open_output(path) as fh:
        fh.write(text)
    return Path(path)


def save_clean(fig, fh, **kwargs) -> None:
    """``fig.savefig(fh, **kwargs)`` with every text printable and no missing-glyph warnings.

    Names from user data reach titles, labels and legends: control characters (a NUL, a tab)
    are escaped, and characters the font lacks (CJK in the default font) are drawn as boxes
    without a warning per glyph.
    """
    import warnings

    from matplotlib.text import Text

    from chmpc.reports.labels import printable

    for t in fig.findobj(Text):
        text = t.get_text()
        if text and not text.isprintable():
            t.set_text(printable(text))
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message="Glyph .* missing from font", category=UserWarning
        )
        fig.savefig(fh, **kwargs)
