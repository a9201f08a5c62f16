"""A ``multipart/form-data`` body the intake already holds, split into its parts.

python-multipart's parser finds the boundaries; each part is then a view of the body, not a copy
(a fresh copy of a 130 KB camera frame is page-faulted in by the kernel: on this VM copying six
cost more than finding them). Starlette's form reader, which ``/plan`` used before, writes every
part into a spooled temporary file and reads it back (1.3 of a Tiny ``/plan``'s 38 ms here, and
a temp file for parts over 1 MB): the body is in memory already, bounded by ``max_body_mb``, so
the parts are too.
"""

from __future__ import annotations

from dataclasses import dataclass

from python_multipart.exceptions import FormParserError, MultipartParseError
from python_multipart.multipart import MultipartParser, parse_options_header

MAX_PARTS = 32  # six cameras and a meta part, with room for what a client adds
MAX_HEADERS = 8  # per part: Content-Disposition, Content-Type and a few a client may add


class MultipartError(ValueError):
    """A body that is not readable multipart; the message says why (it goes back to the client)."""


@dataclass(frozen=True)
class Part:
    name: str
    filename: str | None  # None: a plain field, not a file
    content_type: str | None
    data: memoryview  # read-only, of the body: it lives as long as the part


class _Collector:
    """The parser's callbacks: each part's headers, and where its data lies in the body."""

    def __init__(self, body: bytes):
        self.body, self.view, self.parts = body, memoryview(body).toreadonly(), []
        self.headers: list[list[bytes]] = []
        self.pieces: list[tuple[bytes, int, int]] = []

    def callbacks(self) -> dict:
        return {"on_part_begin": self.begin, "on_header_field": self.field, "on_header_value": self.value,
                "on_part_data": self.data, "on_part_end": self.end}  # fmt: skip

    def begin(self) -> None:
        if len(self.parts) >= MAX_PARTS:
            raise MultipartError(f"more than {MAX_PARTS} parts")
        self.headers, self.pieces = [], []

    def field(self, data: bytes, start: int, end: int) -> None:
        self.headers.append([data[start:end], b""])

    def value(self, data: bytes, start: int, end: int) -> None:
        self.headers[-1][1] += data[start:end]

    def data(self, data: bytes, start: int, end: int) -> None:
        self.pieces.append((data, start, end))

    def end(self) -> None:
        head = {k.strip().lower(): v.strip() for k, v in self.headers}
        disposition, options = parse_options_header(head.get(b"content-disposition", b""))
        if disposition != b"form-data" or b"name" not in options:
            raise MultipartError("every part needs a Content-Disposition: form-data header with a name")
        filename = options.get(b"filename")
        ctype = head.get(b"content-type")
        self.parts.append(Part(
            name=options[b"name"].decode("utf-8", "replace"),
            filename=None if filename is None else filename.decode("utf-8", "replace"),
            content_type=None if ctype is None else ctype.decode("latin-1"),
            data=self._joined(),
        ))  # fmt: skip

    def _joined(self) -> memoryview:
        """The part's data: a view of the body when every piece lies in it end to end, as they
        do when the whole body is written at once; joined otherwise (the parser may hand a run it
        held back, one that began like the delimiter, from its own copy)."""
        pieces, body = self.pieces, self.body
        if not pieces:
            return memoryview(b"")
        contiguous = all(d is body for d, _, _ in pieces) and all(
            a[2] == b[1] for a, b in zip(pieces, pieces[1:], strict=False)
        )
        if contiguous:
            return self.view[pieces[0][1] : pieces[-1][2]]
        return memoryview(b"".join(d[s:e] for d, s, e in pieces))


def parse(body: bytes, content_type: str) -> list[Part]:
    """``body`` with its ``Content-Type`` header -> its parts, in order. Raises MultipartError."""
    _, options = parse_options_header(content_type)
    boundary = options.get(b"boundary")
    if not boundary:
        raise MultipartError("the Content-Type names no multipart boundary")
    collector = _Collector(body)
    try:
        parser = MultipartParser(boundary, collector.callbacks(), max_header_count=MAX_HEADERS)
        parser.write(body)
        parser.finalize()
    except (FormParserError, MultipartParseError) as err:
        raise MultipartError(f"unreadable multipart body: {err}") from None
    if not collector.parts:
        raise MultipartError("the multipart body has no complete part")
    return collector.parts
