import httpx
import pytest

from service import multipart
from service.multipart import MAX_PARTS, MultipartError
from tests.service.conftest import multipart as multipart_kwargs

BOUNDARY = b"b0undary"
META = {"command": "left"}
CTYPE = "multipart/form-data; boundary=" + BOUNDARY.decode()


def encoded(files: list, data: dict | None = None) -> tuple[bytes, str]:
    """A body as a client library writes it (httpx's encoder, not ours)."""
    request = httpx.Request("POST", "http://x/plan", files=files, data=data)
    return request.read(), request.headers["content-type"]


def by_hand(*parts: bytes, end: bytes = b"--" + BOUNDARY + b"--\r\n") -> bytes:
    return b"".join(b"--" + BOUNDARY + b"\r\n" + p + b"\r\n" for p in parts) + end


def file_part(name: str, data: bytes) -> bytes:
    return (f'Content-Disposition: form-data; name="{name}"; filename="{name}.jpg"\r\n'
            "Content-Type: image/jpeg\r\n\r\n").encode() + data  # fmt: skip


def test_parts_come_back_byte_exact_with_names_filenames_and_types():
    files = [("CAM_FRONT", ("f.jpg", b"\xff\xd8\xff" + bytes(range(256)) * 40, "image/jpeg")),
             ("CAM_BACK", ("b.png", b"\x89PNG\r\n\x1a\n" + b"\x00" * 999, "image/png"))]  # fmt: skip
    body, ctype = encoded(files, {"meta": '{"command": "left"}'})
    by_name = {p.name: p for p in multipart.parse(body, ctype)}
    assert set(by_name) == {"CAM_FRONT", "CAM_BACK", "meta"}
    assert by_name["CAM_FRONT"].data == files[0][1][1] and by_name["CAM_FRONT"].filename == "f.jpg"
    assert by_name["CAM_BACK"].data == files[1][1][1] and by_name["CAM_BACK"].content_type == "image/png"
    assert by_name["meta"].filename is None and by_name["meta"].data == b'{"command": "left"}'


@pytest.mark.parametrize("data", [
    b"a\r\n--" + BOUNDARY[:-1] + b"!tail",  # all but the delimiter's last byte, then not it
    b"\r\n--" + BOUNDARY[:3],  # a delimiter's start at the very end of the part
    b"\r\n-\r\n--\r\n--" + BOUNDARY + b"x",  # the whole boundary, but not at a line's start + end
    b"",
])  # fmt: skip
def test_data_that_looks_like_the_delimiter_is_kept_whole(data):
    """Bytes that start like the delimiter and are not one stay in the part, exactly as sent."""
    (part,) = multipart.parse(by_hand(file_part("CAM_FRONT", data)), CTYPE)
    assert part.data == data


@pytest.mark.parametrize("body, ctype, why", [
    (by_hand(file_part("CAM_FRONT", b"x")), "multipart/form-data", "boundary"),
    (b"garbage with no delimiter", CTYPE, "unreadable"),
    (by_hand(), CTYPE, "no complete part"),
    (by_hand(b"Content-Type: image/jpeg\r\n\r\nx"), CTYPE, "Content-Disposition"),
    (by_hand(b'Content-Disposition: attachment; name="x"\r\n\r\nx'), CTYPE, "Content-Disposition"),
    (by_hand(*[file_part(f"p{i}", b"x") for i in range(MAX_PARTS + 1)]), CTYPE, "more than"),
    (by_hand(b"".join(f"X-{i}: y\r\n".encode() for i in range(50)) + b"\r\nx"), CTYPE, "unreadable"),
])  # fmt: skip
def test_unreadable_bodies_raise_with_a_reason(body, ctype, why):
    with pytest.raises(MultipartError, match=why):
        multipart.parse(body, ctype)


def test_a_truncated_body_keeps_only_its_complete_parts():
    body = by_hand(file_part("CAM_FRONT", b"first"), file_part("CAM_BACK", b"second"), end=b"")
    cut = body[: body.rindex(b"second") + 3]
    assert [(p.name, p.data) for p in multipart.parse(cut, CTYPE)] == [("CAM_FRONT", b"first")]


def test_the_service_answers_an_unreadable_body_400_and_keeps_serving(server, scene_jpegs):
    bad = by_hand(b"Content-Type: image/jpeg\r\n\r\nno disposition")
    r = httpx.post(f"{server.url}/plan", content=bad, headers={"content-type": CTYPE}, timeout=30)
    assert r.status_code == 400 and r.json()["reason"] == "bad_multipart", r.text
    r = httpx.post(f"{server.url}/plan", content=b"x", headers={"content-type": "multipart/form-data"})
    assert r.status_code == 400 and "boundary" in r.json()["detail"], r.text
    ok = httpx.post(f"{server.url}/plan", timeout=30, **multipart_kwargs(scene_jpegs[0], META))
    assert ok.status_code == 200, ok.text
