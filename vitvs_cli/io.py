"""Files in and out: images, depth, masks, and atomic writes.

- Images: anything OpenCV reads; returned as (H, W, 3) uint8 RGB.
- Depth: a 16-bit PNG in millimetres (as RealSense writes it) or a .npy in metres; returned as
  (H, W) float32 metres, metric Z along the optical axis; 0 or NaN means unknown.
- Masks: any image; non-zero is foreground; returned as (H, W) bool.
- Writes go to a temporary file in the target directory and are renamed into place, so a
  failure never leaves a half-written output file; a path that cannot be written is an
  OutputFileError naming that path. `write_all` makes several outputs all-or-nothing.
- JSON out is strict JSON (`dumps`): NaN and +-Infinity become null, never bare NaN tokens.
- Settings files in (`read_toml`, `read_json`): parsed, or an InputFileError naming the file.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import tempfile
import tomllib
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np

from .errors import InputFileError, OutputFileError, ShapeError, VitvsWarning


def _check_exists(path: Path) -> None:
    if not path.exists():
        raise InputFileError(path, "file not found")
    if path.is_dir():
        raise InputFileError(path, "is a directory, expected a file")
    if not path.is_file():  # a named pipe or a device would block or stream forever
        raise InputFileError(path, "is not a regular file")


def check_rgb(image: np.ndarray, name: str = "image", grey_ok: bool = False) -> np.ndarray:
    """Require an (H, W, 3) uint8 RGB array (or, with grey_ok, an (H, W) uint8 grey one)."""
    image = np.asarray(image)
    is_grey = grey_ok and image.ndim == 2
    if (not is_grey and (image.ndim != 3 or image.shape[2] != 3)) or image.dtype != np.uint8:
        expected = "(H, W, 3) uint8 RGB or (H, W) uint8 grey" if grey_ok else "(H, W, 3) uint8 RGB"
        raise ShapeError(
            f"{name}: expected an {expected} array, got shape {image.shape} dtype {image.dtype}"
        )
    if image.shape[0] < MIN_IMAGE_SIDE or image.shape[1] < MIN_IMAGE_SIDE:
        h, w = image.shape[:2]
        raise ShapeError(f"{name}: {w}x{h} px is too small ({_TOO_SMALL})")
    return image


#: The smallest image side (px) taken: one ViT patch. Smaller images hold less than one patch
#: of content, and whatever they matched would be made up by the resize to the input size.
MIN_IMAGE_SIDE = 14
_TOO_SMALL = f"{MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} at least, one ViT patch"


#: A median depth above this (metres) is implausible for a wrist or tabletop camera.
MAX_PLAUSIBLE_DEPTH_M = 20.0


def depth_problem(d: np.ndarray) -> str | None:
    """What is wrong with the values of a depth array in metres, or None: one rule for depth
    files (read_depth) and arrays given to a controller (check_depth)."""
    if not (np.issubdtype(d.dtype, np.integer) or np.issubdtype(d.dtype, np.floating)):
        return f"expected integer or float depth, got dtype {d.dtype}"
    if d.size and np.any(d < 0):  # -inf too (NaN compares false: unknown)
        return f"negative depth (min {float(np.nanmin(d)):g} m); depth is metric Z >= 0"
    finite = d[np.isfinite(d)]
    if finite.size and float(finite.max()) > float(np.finfo(np.float32).max):
        return f"depth of {float(finite.max()):g} m is beyond float32 (metres expected)"
    return None


def check_depth(depth, shape: tuple[int, int], name: str = "depth") -> np.ndarray:
    """An (H, W) depth array in metres given to a controller, checked: its shape, float (an
    integer array is refused: a 16-bit depth image, as a RealSense gives it, is millimetres),
    no negative or complex values; a masked array's masked pixels become unknown (NaN). A
    median above MAX_PLAUSIBLE_DEPTH_M warns (millimetres given as metres?)."""
    if isinstance(depth, np.ma.MaskedArray):
        if np.issubdtype(depth.dtype, np.floating):
            depth = depth.filled(np.nan)
        else:
            depth = depth.data
    d = np.asarray(depth)
    if d.shape != tuple(shape):
        raise ShapeError(f"{name} {d.shape} does not match the image {tuple(shape)}")
    if np.issubdtype(d.dtype, np.integer):
        raise ShapeError(
            f"{name}: an integer array ({d.dtype}) is not metres: a 16-bit depth image (as a "
            "RealSense gives it) is millimetres; pass depth / 1000.0 as float metres"
        )
    problem = depth_problem(d)
    if problem is not None:
        raise ShapeError(f"{name}: {problem}")
    warn_implausible_depth(d[::4, ::4], name, stacklevel=4)
    return d


def warn_implausible_depth(values: np.ndarray, name: str, stacklevel: int) -> None:
    """A VitvsWarning when the median of the known depths is above MAX_PLAUSIBLE_DEPTH_M
    (millimetres given as metres?); a far scene is not impossible, so not an error."""
    valid = values[np.isfinite(values) & (values > 0)]
    if valid.size and float(np.median(valid)) > MAX_PLAUSIBLE_DEPTH_M:
        warnings.warn(
            f"{name}: median depth above {MAX_PLAUSIBLE_DEPTH_M:g} m is implausible for the "
            "camera; millimetres given as metres? (depth is metric Z in metres)",
            VitvsWarning,
            stacklevel=stacklevel,
        )


@contextlib.contextmanager
def quiet_stderr() -> Iterator[None]:
    """Silence what C libraries (libpng, libjpeg) print on file descriptor 2 themselves: the
    caller reports the problem in its own words, once."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real stderr (embedded): nothing to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _truncated(path: Path) -> str | None:
    """Why an image file is visibly cut short, or None. OpenCV decodes a truncated JPEG with
    a grey bottom and only a libjpeg warning: a JPEG is complete when its end-of-image marker
    follows the first scan of the main image (found by walking the segments, so an EXIF
    thumbnail's own marker does not count; data after the marker, as phones append a video to
    "motion photos", is allowed). A structure this walk cannot follow is left to OpenCV."""
    try:
        with open(path, "rb") as f:
            if f.read(3) != b"\xff\xd8\xff":
                return None
            data = f.read()
    except OSError:
        return None
    data = b"\xff" + data  # from the first marker after SOI
    i, n = 0, len(data)
    while i + 1 < n:
        if data[i] != 0xFF:
            return None  # not a marker where one belongs: OpenCV decides
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0xD9:  # end of image before any scan
            return None
        if 0xD0 <= marker <= 0xD8 or marker == 0x01:  # markers without a length
            i += 2
            continue
        if i + 4 > n:
            break
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if marker == 0xDA:  # start of scan: entropy-coded data, FF is stuffed, so the
            if data.find(b"\xff\xd9", i + 2 + length) != -1:  # next FFD9 is the EOI marker
                return None
            return "truncated JPEG (no end-of-image marker)"
        i += 2 + length
    return "truncated JPEG (its headers end before the image data)"


def _imread(path: Path, what: str, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """cv2.imread(path, flags) with one error of ours for an unreadable or cut file."""
    problem = _truncated(path)
    if problem is not None:
        raise InputFileError(path, problem)
    try:
        with quiet_stderr():
            img = cv2.imread(str(path), flags)
    except cv2.error as e:  # OpenCV refuses rather than fails for some files
        why = "too large to decode" if "MAX_IMAGE_PIXELS" in str(e) else "OpenCV refused it"
        raise InputFileError(path, f"cannot read as {what} ({why})") from None
    if img is None:
        raise InputFileError(path, f"cannot read as {what} (unsupported or corrupt file)")
    return img


def read_image(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB, turned upright as its EXIF orientation says (as viewers show a
    phone photo). Grey images are expanded; alpha is dropped; 16-bit is scaled."""
    path = Path(path)
    _check_exists(path)
    # ANYCOLOR drops alpha and, unlike UNCHANGED, applies the EXIF orientation
    img = _imread(path, "an image", cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR)
    if img.dtype == np.uint16:
        img = (img / 257.0).round().astype(np.uint8)
    elif img.dtype != np.uint8:
        raise InputFileError(path, f"unsupported pixel type {img.dtype}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if img.shape[0] < MIN_IMAGE_SIDE or img.shape[1] < MIN_IMAGE_SIDE:
        raise InputFileError(path, f"{img.shape[1]}x{img.shape[0]} px is too small ({_TOO_SMALL})")
    return np.ascontiguousarray(img)


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputFileError(path, "file not found") from None
    except IsADirectoryError:
        raise InputFileError(path, f"is a directory, expected {what}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputFileError(path, f"cannot read ({e})") from None


#: what a JSON or TOML parser raises on a file it cannot read: its decode error (a ValueError),
#: the ValueError of an integer literal over Python's 4300 digits, and RecursionError on
#: arrays nested too deeply
PARSE_ERRORS = (ValueError, RecursionError)


def parse_error_text(e: BaseException) -> str:
    """A short reason for one of PARSE_ERRORS ("Expecting value at line 3", ...)."""
    if isinstance(e, json.JSONDecodeError):
        return f"{e.msg} at line {e.lineno}"
    if isinstance(e, RecursionError):
        return "nested too deeply"
    if "digits" in str(e) and "integer" in str(e):
        return "a number with too many digits"
    return str(e).splitlines()[0] if str(e) else type(e).__name__


def read_toml(path: str | Path, what: str = "a TOML file") -> dict:
    """The parsed TOML file; a missing, unreadable or invalid file is an InputFileError.
    `what` names what a directory given in its place should have been ("a scene file")."""
    path = Path(path)
    text = _read_text(path, what)
    try:
        return tomllib.loads(text)
    except PARSE_ERRORS as e:
        raise InputFileError(path, f"not valid TOML ({parse_error_text(e)})") from None


def read_json(path: str | Path, what: str = "a JSON file"):
    """The parsed JSON file; a missing, unreadable or invalid file is an InputFileError."""
    path = Path(path)
    text = _read_text(path, what)
    try:
        return json.loads(text)
    except PARSE_ERRORS as e:
        raise InputFileError(path, f"not valid JSON ({parse_error_text(e)})") from None


def typed_value(path: Path, where: str, value, kind: str):
    """A value read from a config file (TOML), checked against `kind`; InputFileError naming
    the file and the key (`where`) otherwise.

    kinds: "int", "float" (finite; an int is accepted, returned as float), "str", "vecN" (a
    list of N numbers -> tuple of floats), "strs" (a non-empty list of strings -> tuple),
    "trials" (an int, or a list of ints -> tuple).
    """

    def num(v):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise InputFileError(path, f"{where}: expected a number, got {v!r}")
        if not math.isfinite(v):  # TOML has inf and nan; no setting of vitvs means them
            raise InputFileError(path, f"{where}: expected a finite number, got {v!r}")
        return float(v)

    def is_int(v) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    if kind == "int":
        if not is_int(value):
            raise InputFileError(path, f"{where}: expected an integer, got {value!r}")
        return value
    if kind == "float":
        return num(value)
    if kind == "str":
        if not isinstance(value, str):
            raise InputFileError(path, f"{where}: expected a string, got {value!r}")
        return value
    if kind.startswith("vec"):
        n = int(kind[3:])
        if not isinstance(value, list) or len(value) != n:
            raise InputFileError(path, f"{where}: expected a list of {n} numbers, got {value!r}")
        return tuple(num(v) for v in value)
    if kind == "strs":
        if not (isinstance(value, list) and value and all(isinstance(v, str) for v in value)):
            raise InputFileError(
                path, f"{where}: expected a non-empty list of strings, got {value!r}"
            )
        return tuple(value)
    if kind == "trials":
        if is_int(value):
            return value
        if isinstance(value, list) and all(is_int(v) for v in value):
            return tuple(value)
        raise InputFileError(
            path, f"{where}: expected an integer or a list of integers, got {value!r}"
        )
    raise ValueError(f"typed_value: unknown kind {kind!r}")


def read_depth(path: str | Path, expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) float32 metres from a 16-bit PNG in millimetres or a .npy in metres."""
    path = Path(path)
    _check_exists(path)
    if path.suffix.lower() == ".npy":
        d = _read_npy(path)
        if d.ndim != 2:
            raise InputFileError(path, f"expected a 2-D depth array, got {d.shape} {d.dtype}")
        if np.issubdtype(d.dtype, np.integer):
            # as the Python API refuses it (io.check_depth): integers are a depth image's
            # millimetres, and a twist from them taken as metres would be made up
            raise InputFileError(
                path,
                f"an integer array ({d.dtype}) is not metres: save float metres "
                "(depth / 1000.0) as .npy, or millimetres as a 16-bit PNG",
            )
        if not np.issubdtype(d.dtype, np.floating):
            raise InputFileError(path, f"expected a 2-D float depth array, got {d.shape} {d.dtype}")
        problem = depth_problem(d)
        if problem is not None:
            raise InputFileError(path, problem)
        d = d.astype(np.float32)
        _check_depth_unit(path, d)
    else:
        raw = _imread(path, "a depth image")
        if raw.ndim != 2 or raw.dtype != np.uint16:
            raise InputFileError(
                path,
                f"expected a single-channel 16-bit PNG in millimetres, got {raw.dtype} "
                f"with shape {raw.shape}",
            )
        d = raw.astype(np.float32) / 1000.0
    if expected_size is not None and d.shape != tuple(expected_size):
        raise InputFileError(
            path,
            f"depth is {d.shape[1]}x{d.shape[0]}, the image is "
            f"{expected_size[1]}x{expected_size[0]}",
        )
    if not np.any(np.isfinite(d) & (d > 0)):
        raise InputFileError(path, "no valid depth: every pixel is 0, NaN or infinite")
    return d


def _read_npy(path: Path) -> np.ndarray:
    """The array of a .npy file; a file that is not one (text, an .npz, a pickle) is an
    InputFileError saying what it is, not numpy's advice to unpickle it."""
    try:
        with open(path, "rb") as f:
            head = f.read(6)
    except OSError as e:
        raise InputFileError(path, f"cannot read ({e.strerror or e})") from None
    if head != b"\x93NUMPY":
        what = "an .npz archive" if head[:2] == b"PK" else "no NumPy header"
        raise InputFileError(path, f"not a .npy array file ({what})")
    try:
        return np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user error
        if isinstance(e, ValueError) and "pickle" in str(e):
            raise InputFileError(path, "holds Python objects, not a numeric array") from None
        raise InputFileError(path, f"cannot read as .npy ({type(e).__name__}: {e})") from None


def _check_depth_unit(path: Path, d: np.ndarray) -> None:
    """Warn (VitvsWarning) when a .npy depth looks like millimetres (or cm) taken as metres."""
    valid = d[np.isfinite(d) & (d > 0)]
    if valid.size == 0:
        return
    med = float(np.median(valid))
    if med > MAX_PLAUSIBLE_DEPTH_M:
        unit = "millimetres" if med > 200 else "centimetres"
        warnings.warn(
            f"{path}: median depth {med:g} m is implausible for the camera; this .npy "
            f"looks like {unit} (.npy depth must be in metres)",
            VitvsWarning,
            stacklevel=3,
        )


def read_mask(path: str | Path, expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) bool; non-zero pixels are foreground. An empty mask is an error. A mask with an
    alpha channel that varies (a cut-out exported by an image editor) is read by its alpha;
    one with the same alpha everywhere (opaque, or a layer at one opacity), like any colour
    mask, by its colour channels."""
    path = Path(path)
    _check_exists(path)
    m = _imread(path, "a mask image")
    if m.ndim == 3 and m.shape[2] in (2, 4):  # grey + alpha, colour + alpha
        alpha, colour = m[..., -1], m[..., :-1]
        m = alpha if alpha.min() != alpha.max() else colour.max(axis=2)
    elif m.ndim == 3:
        m = m.max(axis=2)
    m = m > 0
    if expected_size is not None and m.shape != tuple(expected_size):
        raise InputFileError(
            path,
            f"mask is {m.shape[1]}x{m.shape[0]}, the image is "
            f"{expected_size[1]}x{expected_size[0]}",
        )
    if not m.any():
        raise InputFileError(path, "mask is empty (no foreground pixel)")
    return m


def temp_beside(path: Path) -> Path:
    """A new empty temporary file next to `path`, with the permissions a plain open() gives.
    OutputFileError naming `path` if it cannot be made."""
    path = Path(path)
    with naming_output(path):
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
        os.close(fd)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
    return Path(tmp)


#: The names temp_beside gives: `.<name>.<random>.<suffix>` (stale ones are removed on resume).
def temp_pattern(name: str) -> str:
    """A glob for the temporary files temp_beside makes for files matching `name`."""
    return f".{name}.*"


@contextlib.contextmanager
def naming_output(path: str | Path) -> Iterator[None]:
    """Turn an OSError raised while writing `path` (or its hidden temporary file) into an
    OutputFileError that names `path`, the file the user asked for."""
    try:
        yield
    except OutputFileError:
        raise
    except OSError as e:
        raise OutputFileError(path, e.strerror or type(e).__name__) from None


def make_folder(folder: str | Path, named: str | Path) -> None:
    """Create `folder` and its parents for the output `named`; an OutputFileError naming it
    where that cannot be done ("a/b is a file, not a folder" rather than "File exists")."""
    folder = Path(folder)
    with naming_output(named):
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError):
            in_way = next((p for p in (folder, *folder.parents) if p.is_file()), None)
            if in_way is None:
                raise
            raise OutputFileError(named, f"{in_way} is a file, not a folder") from None


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` only if the block succeeds.
    Any OSError of the write is an OutputFileError naming `path`."""
    path = Path(path)
    make_folder(path.parent, path)
    tmp = temp_beside(path)
    try:
        with naming_output(path):
            yield tmp
            os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_all(writers: Iterable[tuple[Path, Callable[[], object]]]) -> list[Path]:
    """The one write path of `match` and `rotate`: (path, writer) pairs, each writer
    writing its one file `path` atomically. An OSError of a writer becomes an OutputFileError
    naming its `path` (the file the user gave, not a temporary one or a parent folder); if one
    fails (or the command is interrupted) the files already written are removed and the files
    they replaced are put back, so that a failed command leaves the outputs as they were.
    Returns the paths."""
    writers = list(writers)
    made = _missing_parents(Path(p) for p, _ in writers)
    written: list[Path] = []
    kept: dict[Path, Path] = {}
    try:
        kept = _keep_old(Path(p) for p, _ in writers)
        for path, w in writers:
            with naming_output(path):
                w()
            written.append(Path(path))
    except BaseException:
        with _signals_held():  # a second Ctrl-C must not stop the rollback half-way
            for p, old in kept.items():
                with contextlib.suppress(OSError):
                    os.replace(old, p)  # atomic: the path is never missing
            for p in written:
                if p not in kept:
                    p.unlink(missing_ok=True)
            for d in made:  # the folders this command made for its outputs, deepest first
                with contextlib.suppress(OSError):
                    d.rmdir()  # only if empty
        raise
    with _signals_held():
        for old in kept.values():
            old.unlink(missing_ok=True)
    return written


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM held back for the block (delivered after it), where the platform
    can hold them and this is the main thread."""
    import signal
    import threading

    if not hasattr(signal, "pthread_sigmask") or (
        threading.current_thread() is not threading.main_thread()
    ):
        yield
        return
    before = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


def refuse_overwriting(outputs: dict[str, Path | None], inputs: dict[str, Path | None]) -> None:
    """OutputFileError where an output path names one of the command's input files (the
    command would replace its own input: `--viz current.png`), lies inside an input folder
    (a Hugging Face weights directory), or names another output: checked before anything is
    read or written. Paths are compared with links and `..` resolved (a hard link of an
    input is another name: the rename replaces only it). Keys name the option or input, for
    the message."""
    seen: dict[str, str] = {}
    folders: list[tuple[str, str]] = []
    for name, p in inputs.items():
        if p is not None:
            real = os.path.realpath(p)
            seen.setdefault(real, name)
            if os.path.isdir(real):
                folders.append((real.rstrip(os.sep) + os.sep, name))
    for option, p in outputs.items():
        if p is None:
            continue
        real = os.path.realpath(p)
        if real in seen:
            raise OutputFileError(p, f"{option} names the {seen[real]} file too; give another path")
        inside = next((n for d, n in folders if real.startswith(d)), None)
        if inside is not None:
            raise OutputFileError(p, f"{option} lies inside the {inside} folder; give another path")
        seen[real] = option


def _keep_old(paths: Iterable[Path]) -> dict[Path, Path]:
    """{path: a hard link beside it} of the outputs that exist already, for write_all to put
    back when the command fails. Every writer renames a new file onto its path, so the link
    keeps the old contents; where links cannot be made, a copy."""
    import shutil

    kept: dict[Path, Path] = {}
    try:
        for p in paths:
            if p in kept or not (p.is_file() or p.is_symlink()) or p.is_dir():
                continue
            tmp = temp_beside(p)
            kept[p] = tmp
            with naming_output(p):
                tmp.unlink()
                try:
                    os.link(p, tmp, follow_symlinks=False)
                except OSError:
                    shutil.copy2(p, tmp, follow_symlinks=False)
    except BaseException:
        for tmp in kept.values():
            tmp.unlink(missing_ok=True)
        raise
    return kept


def _missing_parents(paths: Iterable[Path]) -> list[Path]:
    """The folders above `paths` that do not exist yet, deepest first."""
    out: set[Path] = set()
    for p in paths:
        for d in Path(p).absolute().parents:
            if d.exists():
                break
            out.add(d)
    return sorted(out, key=lambda d: len(d.parts), reverse=True)


def finite_json(obj):
    """`obj` with every NaN / +-Infinity float replaced by None (JSON null), numpy arrays and
    scalars as lists and numbers, paths as strings: something json.dumps(allow_nan=False)
    takes. Strict JSON readers (browsers, jq, most languages) reject bare NaN tokens."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite_json(obj.tolist())
    if isinstance(obj, np.generic):
        return finite_json(obj.item())
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps(obj, indent: int | None = None) -> str:
    """Strict JSON text of `obj` (see finite_json): the one JSON encoder of every output."""
    return json.dumps(finite_json(obj), indent=indent, default=json_default, allow_nan=False)


def write_json(path: str | Path, obj) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(dumps(obj, indent=2) + "\n")
    return Path(path)


def write_npz(path: str | Path, **arrays) -> Path:
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    return Path(path)


def write_image(path: str | Path, rgb: np.ndarray) -> Path:
    path = Path(path)
    ext = path.suffix.lower() or ".png"
    ok, buf = cv2.imencode(ext, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise InputFileError(path, f"cannot encode an image as {ext}")
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())
    return path


def json_default(o):
    """json.dumps(default=...): numpy arrays and scalars, paths."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_jsonl(path: Path, notes: list[str]) -> list[tuple[int, dict]]:
    """(line number, object) for every line of a JSONL file.

    Only a partial last line -- one without its newline, left by a writer killed mid-line --
    is skipped (with a note naming the file in `notes`); any other line that is not a JSON
    object, the complete last one included, is an InputFileError naming the file and line.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as e:
        raise InputFileError(path, f"cannot read ({e.strerror or e})") from None
    pieces = text.split("\n")
    partial = len(pieces)  # the line after the last newline: partial if not empty
    lines = [(i, s) for i, s in enumerate(pieces, 1) if s.strip()]
    out = []
    for i, line in lines:
        try:
            obj = json.loads(line)
        except PARSE_ERRORS:
            if i == partial:
                notes.append(
                    f"{path}: skipped a truncated last line (line {i}; a job killed mid-write)"
                )
                continue
            raise InputFileError(
                path,
                f"line {i} is not valid JSON (only a partial last line is skipped); "
                "remove that line (servo-sim and grasp-sim: or start the directory again "
                "with --overwrite)",
            ) from None
        if not isinstance(obj, dict):
            raise InputFileError(
                path, f"line {i}: expected a JSON object, got {type(obj).__name__}"
            )
        out.append((i, obj))
    return out
