"""Atomic file output: every file is written to a temporary file in its folder and then
renamed into place, so a crash or a kill never leaves a partial file under the real name."""

import contextlib
import io
import json
import os
import tempfile
import tomllib
import zipfile
from pathlib import Path

#: What reading a damaged or foreign ``.npz`` (``numpy.load(..., allow_pickle=False)``)
#: raises: a pickle is refused with ValueError, a truncated archive with BadZipFile.
NPZ_ERRORS = (OSError, EOFError, KeyError, ValueError, TypeError, zipfile.BadZipFile)


def npz_meta(z, fmt, version, what):
    """The JSON metadata (``z["meta"]``) of a ``.npz`` record opened with
    ``allow_pickle=False``, checked to be of format ``fmt`` and ``version``; raises
    ValueError naming ``what`` otherwise."""

    meta = json.loads(str(z["meta"][()]))
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise ValueError(f"not a lunarnav {what}")
    if meta.get("version") != version:
        raise ValueError(f"{what} version {meta.get('version')!r}, this lunarnav reads "
                         f"version {version}")
    return meta


def _umask():
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _fsync_dir(folder):
    """Make a rename durable (best effort: not every file system supports it)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_file(path):
    """Context manager yielding a temporary path beside ``path``; at a normal exit the
    file written there is fsynced and renamed to ``path``, after an error it is removed.

    For writers that want a file name (pyarrow, matplotlib): ``with atomic_file(p) as tmp:
    writer(tmp)``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        os.chmod(tmp, 0o666 & ~_umask())
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def private_dir(path):
    """Create the folder ``path`` readable and writable by this user only (mode 0700,
    whatever the umask), and so each missing parent, for the caches and scratch folders
    the project creates; an existing folder is left as it is. Returns ``path``."""
    path = os.path.abspath(os.fspath(path))
    if os.path.isdir(path):
        return path
    private_dir(os.path.dirname(path))
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        return path
    os.chmod(path, 0o700)  # mkdir's mode is masked by the umask
    return path


def atomic_write_bytes(path, data):
    """Write ``data`` (bytes) to ``path`` atomically (temporary file + fsync + rename)."""
    with atomic_file(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return Path(path)


def atomic_write_text(path, text):
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj, sort_keys=False):
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=sort_keys) + "\n")


def write_csv(frame, path, **kw):
    """Write a pandas DataFrame as CSV atomically (full float precision)."""
    buf = io.StringIO()
    frame.to_csv(buf, index=False, float_format=kw.pop("float_format", "%.10g"), **kw)
    return atomic_write_text(path, buf.getvalue())


def read_json_object(path, error, what):
    """The JSON object (a dict) in the file ``path``; a file that is not one raises
    ``error`` (an exception class) naming the file and what to do (``what``: what the
    folder holds, e.g. "campaign")."""
    try:
        with open(path, "rb") as fh:
            obj = json.loads(fh.read())
        why = "" if isinstance(obj, dict) else " (not a JSON object)"
    except ValueError as exc:
        why = f" ({exc})"
    if why:
        raise error(f"{path} is damaged{why}: restore it, or use --force to discard the "
                    f"{what} in that folder and fly it again")
    return obj


def read_toml(path, error):
    """The TOML file ``path`` as a dict; a syntax error raises ``error`` (an exception class)
    naming the file and the place."""

    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: TOML syntax error: {exc}") from None


def float_csv_text(frame):
    """CSV text of a DataFrame of numbers with every float written exactly (the shortest
    repr that reads back to the same double), many times faster than ``float_format``."""
    lines = [",".join(map(str, frame.columns))]
    lines.extend(",".join(map(repr, row)) for row in frame.to_numpy(dtype=float).tolist())
    return "\n".join(lines) + "\n"


#: Figure file formats (``--figure-format``): extension -> MIME type.
FIGURE_FORMATS = {"png": "image/png", "svg": "image/svg+xml", "pdf": "application/pdf"}
#: savefig metadata per format: no creation date, so the same figure gives the same bytes
_FIGURE_METADATA = {"png": None, "svg": {"Date": None}, "pdf": {"CreationDate": None}}


def figure_format_of(path):
    """The figure format a file name asks for (its extension, one of
    :data:`FIGURE_FORMATS`); ValueError naming the path otherwise."""
    fmt = Path(path).suffix[1:].lower()
    if fmt not in FIGURE_FORMATS:
        raise ValueError(f"{path}: a figure is written as {', '.join(FIGURE_FORMATS)} (its "
                         f"extension), not {fmt or 'without an extension'!r}")
    return fmt


def figure_bytes(fig, fmt="png", dpi=120):
    """A matplotlib Figure as the bytes of a ``fmt`` file (:data:`FIGURE_FORMATS`), through
    the Agg canvas (no pyplot, no backend switch); SVG ids and PDF bytes do not depend on
    the date or on chance."""
    if fmt not in FIGURE_FORMATS:
        raise ValueError(f"figure format {fmt!r}: expected one of {', '.join(FIGURE_FORMATS)}")
    import matplotlib  # here: matplotlib loads only when a figure is drawn
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # here: as above

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    with matplotlib.rc_context({"svg.hashsalt": "lunarnav"}):
        fig.savefig(buf, format=fmt, dpi=dpi, metadata=_FIGURE_METADATA[fmt])
    return buf.getvalue()


def figure_png(fig, dpi=120):
    """A matplotlib Figure as PNG bytes (:func:`figure_bytes`)."""
    return figure_bytes(fig, "png", dpi)


def save_figure(fig, path, dpi=120):
    """Save a matplotlib Figure atomically in the format its extension names (png, svg
    or pdf); returns the path."""
    return atomic_write_bytes(path, figure_bytes(fig, figure_format_of(path), dpi))


def markdown_table(frame, floatfmt="{:.4g}"):
    """A pandas DataFrame as a GitHub-flavoured Markdown table (no extra dependency)."""
    cols = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(cols) + " |", "| " + " | ".join("---" for _ in cols) + " |"]
    for _, row in frame.iterrows():
        cells = []
        for v in row.values:
            if isinstance(v, float):
                cells.append(floatfmt.format(v))
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
