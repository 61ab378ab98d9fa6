"""EXR, PNG, TIFF and JPEG files read and written in row bands (OpenImageIO): peak memory is a
band, not the image. Errors name the file; a full disk says so.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import threading
from pathlib import Path

import numpy as np

from .base import FormatError, MissingFileError


def _oiio():
    import OpenImageIO  # noqa: N813 - the module's own name
    return OpenImageIO


def _channel_indices(spec, path, wanted):
    names = list(spec.channelnames)
    for choice in wanted:
        if all(c in names for c in choice):
            return [names.index(c) for c in choice]
    raise FormatError(f"{path}: has channels {names}, expected {' or '.join('/'.join(c) for c in wanted)}")


def _library_error(text, fallback="unknown error"):
    """One line of an image library's error text: its last distinct line, without the
    "EXR Error (path):" prefix that OpenEXR repeats on every line."""
    lines = [line.strip() for line in str(text or "").splitlines() if line.strip()]
    if not lines:
        return fallback
    line = lines[-1]
    if line.startswith("EXR Error (") and "): " in line:
        line = line.split("): ", 1)[1]
    return line


_stderr_lock = threading.Lock()


_stderr_hold = {"depth": 0, "saved": None, "sink": None}


@contextlib.contextmanager
def quiet_openexr():
    """Keep OpenEXR's own messages off stderr while OpenImageIO reads.

    For a damaged file OpenEXR prints two to five lines of its own straight to
    file descriptor 2 before OpenImageIO returns the error that we report in
    one line. During the call, fd 2 goes to a temporary file; afterwards
    everything written there except OpenEXR's "(EXR_ERR_...)" lines is
    written to the real stderr. Nested and concurrent callers share one
    redirection (the last one out restores fd 2), so reads stay concurrent, and
    a caller reading many images (a band of every light) holds it once for all.
    """
    with _stderr_lock:
        if _stderr_hold["depth"] == 0:
            # (Python's own buffered stderr text may land in the file too: it is written back.)
            try:
                if _stderr_hold["sink"] is None:
                    _stderr_hold["sink"] = tempfile.TemporaryFile()
                _stderr_hold["saved"] = os.dup(2)
            except OSError:             # no fd 2 (a windowed process) or no temporary file: nothing to hide
                _stderr_hold["saved"] = None
            if _stderr_hold["saved"] is not None:
                os.dup2(_stderr_hold["sink"].fileno(), 2)
        _stderr_hold["depth"] += 1
    try:
        yield
    finally:
        with _stderr_lock:
            _stderr_hold["depth"] -= 1
            if _stderr_hold["depth"] == 0 and _stderr_hold["saved"] is not None:
                saved, fd = _stderr_hold["saved"], _stderr_hold["sink"].fileno()
                os.dup2(saved, 2)
                os.close(saved)
                _stderr_hold["saved"] = None
                size = os.fstat(fd).st_size
                if size:
                    os.lseek(fd, 0, os.SEEK_SET)
                    held = os.read(fd, size)
                    os.ftruncate(fd, 0)
                    os.lseek(fd, 0, os.SEEK_SET)
                    kept = b"".join(line for line in held.splitlines(keepends=True) if b"(EXR_ERR_" not in line)
                    if kept:
                        os.write(2, kept)


class ImageReader:
    """An open image whose rows are read in bands: peak memory is the band, not the image.

    channels: list of alternative channel-name tuples, the first present is used.
    """

    def __init__(self, path, channels=(("R", "G", "B"),), size=None):
        oiio = _oiio()
        self.path = Path(path)
        self._input = None
        if self.path.is_dir():
            raise FormatError(f"{self.path}: is a folder, not an image file")
        if not self.path.is_file():
            raise MissingFileError(f"{self.path}: file not found")
        try:
            os.close(os.open(self.path, os.O_RDONLY))
        except OSError as exc:
            raise FormatError(f"{self.path}: cannot read file ({exc.strerror or exc})") from None
        with quiet_openexr():
            self._input = oiio.ImageInput.open(str(self.path))
            error = oiio.geterror() if self._input is None else ""
        if self._input is None:
            raise FormatError(f"{self.path}: cannot read image ({_library_error(error, 'unknown format')})")
        self._exr = self._input.format_name() == "openexr"
        spec = self._input.spec()
        self.width, self.height = spec.width, spec.height
        if size is not None and (self.width, self.height) != tuple(size):
            self.close()
            raise FormatError(f"{self.path}: image is {self.width} x {self.height}, expected {size[0]} x {size[1]}")
        self._indices = _channel_indices(spec, self.path, channels)
        self._lo, self._hi = min(self._indices), max(self._indices) + 1
        # 0 for float pixels (EXR half/float: linear values), else the integer bit depth.
        self.bits = 0 if spec.format.basetype in (oiio.HALF, oiio.FLOAT, oiio.DOUBLE) else \
            spec.get_int_attribute("oiio:BitsPerSample", spec.format.size() * 8)
        # Half pixels are read as half and widened by NumPy: 23% faster than asking for float.
        self._kind = "half" if spec.format.basetype == oiio.HALF else "float"

    def _scanlines(self, row_begin, row_end, kind):
        """read_scanlines, OpenEXR's own messages held back (:func:`quiet_openexr`); errors are FormatError."""
        if self._exr:
            with quiet_openexr():
                data = self._input.read_scanlines(0, 0, row_begin, row_end, 0, self._lo, self._hi, kind)
                error = "" if data is not None and getattr(data, "size", 1) else \
                    (self._input.geterror() or _oiio().geterror())
        else:
            data = self._input.read_scanlines(0, 0, row_begin, row_end, 0, self._lo, self._hi, kind)
            error = "" if data is not None and getattr(data, "size", 1) else \
                (self._input.geterror() or _oiio().geterror())
        if data is None or (hasattr(data, "size") and data.size == 0):
            raise FormatError(f"{self.path}: cannot read rows {row_begin}-{row_end} "
                              f"({_library_error(error, 'truncated or damaged file')})")
        return data

    def read_rows(self, row_begin, row_end):
        """Rows [row_begin, row_end) as float32 (rows, width, channels); NaN/Inf is an error."""
        data = self._scanlines(row_begin, row_end, self._kind)
        data = np.asarray(data).reshape(row_end - row_begin, self.width, -1)
        order = [i - self._lo for i in self._indices]
        data = data.astype(np.float32) if order == list(range(data.shape[-1])) else data[..., order].astype(np.float32)
        if not np.isfinite(data).all():
            raise FormatError(f"{self.path}: contains NaN or Inf values (rows {row_begin}-{row_end})")
        return data

    def read_codes(self, row_begin, row_end):
        """Rows of an integer image as its own code values (uint8 or uint16 (rows, width, channels))."""
        kind = "uint8" if self.bits <= 8 else "uint16"
        data = self._scanlines(row_begin, row_end, kind)
        data = np.asarray(data).reshape(row_end - row_begin, self.width, -1)
        return data[..., [i - self._lo for i in self._indices]]

    def close(self):
        if self._input is not None:
            self._input.close()
            self._input = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_image(path, channels=(("R", "G", "B"),), size=None):
    """The whole image as float32 (height, width, channels)."""
    with ImageReader(path, channels, size) as reader:
        return reader.read_rows(0, reader.height)


class ImageWriter:
    """An image written in row bands, top to bottom: EXR (``dtype`` half or float) or
    PNG/TIFF/JPEG (uint8, or uint16 with ``dtype="uint16"``, PNG and TIFF only).
    Peak memory is the band, not the image.

    A write that fails raises :class:`FormatError` naming the file and, where the
    system refuses the bytes, why ("no space left on device"); the writer then
    takes no more rows, and :meth:`close` only lets the file go (the caller
    discards it). OpenEXR must never be written again after a failed write: it
    would wait forever on the buffer of the write that failed."""

    _PROBE_BYTES = 1 << 16

    def __init__(self, path, width, height, channels, dtype="half", channel_names=None, compression="zip"):
        oiio = _oiio()
        self.path = Path(path)
        self.width, self.height, self.channels = width, height, channels
        self.is_exr = self.path.suffix.lower() == ".exr"
        # libpng's write errors reach only the error text (the calls succeed); TIFF's error
        # text also holds a harmless complaint about Exif data, so there only results count.
        self._errors_in_text = self.path.suffix.lower() == ".png"
        self._error = None
        if channel_names is None:
            channel_names = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}[channels]
        self.integer = "uint16" if dtype == "uint16" and not self.is_exr else "uint8"
        spec = oiio.ImageSpec(width, height, channels, dtype if self.is_exr else self.integer)
        spec.channelnames = tuple(channel_names)
        if self.path.suffix.lower() == ".png":
            spec.attribute("png:compressionLevel", 3)   # previews: fast zlib, files a little larger
        if self.is_exr:
            spec.attribute("compression", compression)
        elif self.path.suffix.lower() in (".jpg", ".jpeg") and compression.startswith("jpeg:"):
            spec.attribute("compression", compression)      # jpeg:QUALITY
        elif self.path.suffix.lower() in (".tif", ".tiff"):
            spec.attribute("tiff:RowsPerStrip", 16)     # small strips: band reads stay small
        self._out = oiio.ImageOutput.create(str(self.path))
        if self._out is None or not self._out.open(str(self.path), spec):
            detail = (self._out.geterror() if self._out is not None else "") or oiio.geterror()
            self._out = None
            raise FormatError(self._failure(detail))
        self.rows_written = 0

    def _failure(self, detail):
        """The one-line text of a failed write: the system's reason if writing beside the
        file fails too (a full disk, a quota, a read-only disk), else the library's."""
        cause = self._system_cause(self.path.parent)
        if cause:
            return f"{self.path}: cannot write image: {cause}"
        lines = (detail or "").strip().splitlines()
        return f"{self.path}: cannot write image ({lines[0].strip() if lines else 'unknown error'})"

    @classmethod
    def _system_cause(cls, folder):
        """Why ``folder`` takes no more bytes ("no space left on device", lower case), found by
        writing and syncing a small probe file there; None when the probe writes."""
        try:
            fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=folder)
        except OSError as exc:
            return cls._reason(exc)
        try:
            data = memoryview(bytes(cls._PROBE_BYTES))
            while data:
                data = data[os.write(fd, data):]
            os.fsync(fd)
        except OSError as exc:
            return cls._reason(exc)
        finally:
            os.close(fd)
            with contextlib.suppress(OSError):
                os.unlink(probe)
        return None

    @staticmethod
    def _reason(exc):
        text = exc.strerror or str(exc)
        return text[:1].lower() + text[1:]

    def _check(self, ok):
        """Raise (and remember) a failure of the last library call."""
        if ok and not (self._errors_in_text and self._out.has_error):
            return
        self._error = self._failure(self._out.geterror())
        raise FormatError(self._error)

    def write_rows(self, row_begin, pixels):
        """Rows [row_begin, row_begin + len(pixels)) as (rows, width[, channels]); bands in order."""
        if self._error is not None:
            raise FormatError(self._error)
        if self._out is None:
            raise ValueError(f"{self.path}: already closed")
        pixels = np.asarray(pixels)
        if pixels.ndim == 2:
            pixels = pixels[..., None]
        if row_begin != self.rows_written or pixels.shape[1:] != (self.width, self.channels):
            raise ValueError(f"{self.path}: rows {row_begin}+ of shape {pixels.shape[1:]} do not follow "
                             f"row {self.rows_written} of ({self.width}, {self.channels})")
        if self.is_exr:
            data = np.ascontiguousarray(pixels, dtype=np.float32)
        else:
            data = np.ascontiguousarray(pixels, dtype=np.uint16 if self.integer == "uint16" else np.uint8)
        self._check(self._out.write_scanlines(row_begin, row_begin + len(data), 0, data))
        self.rows_written += len(data)

    def close(self):
        """Finish the file; raises :class:`FormatError` if it cannot be written whole.

        A file left short (an error upstream) is let go as it is: OpenEXR closes one
        quietly; PNG, TIFF and JPEG ones are padded with zero rows first, so that their
        libraries do not complain. After a failed write nothing more is written and
        nothing raised (the failure was). The caller discards such a file."""
        if self._out is None:
            return
        out, padded = self._out, True
        try:
            if not self.is_exr:
                rows = max(1, (1 << 16) // self.width)
                zeros = np.zeros((rows, self.width, self.channels), np.uint16 if self.integer == "uint16" else np.uint8)
                while padded and self.rows_written < self.height:
                    count = min(rows, self.height - self.rows_written)
                    padded = out.write_scanlines(self.rows_written, self.rows_written + count, 0, zeros[:count])
                    self.rows_written += count
        finally:
            self._out = None
            ok = out.close()
        if self._error is not None:
            return
        if not (ok and padded) or (self._errors_in_text and out.has_error):
            self._error = self._failure(out.geterror())
            raise FormatError(self._error)
        if self.is_exr and self.rows_written == self.height and not self._exr_complete(self.path):
            # OpenEXR writes its last bytes and the chunk offsets in a destructor that
            # swallows errors: a disk that fills then leaves a file cut short, quietly.
            self._error = self._failure("the file was cut short")
            raise FormatError(self._error)

    @staticmethod
    def _exr_complete(path):
        """Whether a scanline EXR file holds every chunk that its offset table names (a
        few small reads). Files of other kinds (tiled, deep, multi-part) count as complete."""
        try:
            with open(path, "rb") as file:
                head = file.read(1 << 16)
                if head[:4] != b"\x76\x2f\x31\x01":
                    return False
                if int.from_bytes(head[4:8], "little") & 0x1a00:           # tiled, deep or multi-part
                    return True
                at = 8
                while head[at:at + 1] != b"\0":                            # attributes: name, type, size, value
                    if at >= len(head):
                        return len(head) == 1 << 16                         # a header past 64 KiB: not checked
                    at = head.find(b"\0", head.find(b"\0", at) + 1) + 1
                    if at == 0:
                        return len(head) == 1 << 16
                    at += 4 + int.from_bytes(head[at:at + 4], "little", signed=True)
                table = at + 1
                file.seek(table)
                first = int.from_bytes(file.read(8), "little")
                if first <= table or (first - table) % 8:
                    return False                                            # offsets never written
                offsets = np.frombuffer(file.read(first - table - 8), "<u8")
                if len(offsets) * 8 != first - table - 8 or (len(offsets) and offsets.min() < first):
                    return False
                last = int(offsets.max()) if len(offsets) else first
                file.seek(last)
                leader = file.read(8)
                size = os.fstat(file.fileno()).st_size
            return len(leader) == 8 and last + 8 + int.from_bytes(leader[4:], "little", signed=True) <= size
        except (OSError, ValueError):
            return False

    def discard(self):
        """Close without raising: for a file that an error elsewhere leaves unused."""
        with contextlib.suppress(Exception):
            self.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        if exc_type is None:
            self.close()
        else:
            self.discard()


def write_image(path, pixels, channel_names=None, dtype="half", compression="zip"):
    """Write (height, width[, channels]) pixels as EXR (``dtype`` half or float) or PNG/TIFF/JPEG
    (uint8, or uint16 with ``dtype="uint16"`` or uint16 pixels, PNG and TIFF only).
    ``compression``: an EXR's, or ``"jpeg:QUALITY"`` for a JPEG (else OpenImageIO's default)."""
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    height, width, nchannels = pixels.shape
    if pixels.dtype == np.uint16 and Path(path).suffix.lower() != ".exr":
        dtype = "uint16"
    with ImageWriter(path, width, height, nchannels, dtype, channel_names, compression) as writer:
        writer.write_rows(0, pixels)
