"""Bad input over real HTTP: each gets a clear 4xx and an error code, nothing is left on
disk, and afterwards the service still accepts a good job."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from svc_support import Server, assert_error, create, multipart_body

MIB = 1024 * 1024


def _job_dirs(server: Server) -> set[str]:
    root = server.storage.jobs_root
    return {p.name for p in root.iterdir()} if root.is_dir() else set()


@pytest.fixture
def client(server: Server) -> Iterator[httpx.Client]:
    before = _job_dirs(server)
    with server.client() as c:
        yield c
    # the service still works, and refused uploads left nothing behind
    good = create(c := server.client(), Path(os.environ["SVC_SMALL_MP4"]))
    assert good.status_code == 201, good.text
    assert _job_dirs(server) - before == {good.json()["id"]}
    assert c.get(f"/jobs/{good.json()['id']}").json()["state"] == "queued"
    c.close()


@pytest.fixture(autouse=True)
def _small_mp4_env(small_mp4: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SVC_SMALL_MP4", str(small_mp4))


def test_not_a_video_renamed_mp4(client: httpx.Client, tmp_path: Path) -> None:
    fake = tmp_path / "notes.mp4"
    fake.write_text("these are my notes, not a video\n" * 50)
    assert_error(create(client, fake), 415, "unsupported_media_type")


def test_truncated_mp4(client: httpx.Client, small_mp4: Path, tmp_path: Path) -> None:
    half = tmp_path / "half.mp4"
    half.write_bytes(small_mp4.read_bytes()[: small_mp4.stat().st_size // 2])
    assert_error(create(client, half), 422, "invalid_video")


def test_mp4_header_with_garbage(client: httpx.Client, tmp_path: Path) -> None:
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"\x00\x00\x00\x18ftypmp42\x00\x00\x00\x00" + os.urandom(4096))
    assert_error(create(client, junk), 422, "invalid_video")


def test_empty_upload(client: httpx.Client, tmp_path: Path) -> None:
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    assert_error(create(client, empty), 422, "invalid_video")


def test_oversize_declared_length_is_refused_early(client: httpx.Client, tmp_path: Path) -> None:
    big = tmp_path / "big.mp4"
    with big.open("wb") as f:
        f.truncate(3 * MIB)  # limit in the test server: 1 MiB
    start = time.monotonic()
    assert_error(create(client, big), 413, "payload_too_large")
    assert time.monotonic() - start < 10


def test_oversize_stream_is_cut_mid_body(server: Server, client: httpx.Client) -> None:
    sent = [0]

    def chunks() -> Iterator[bytes]:
        head = b"\x00\x00\x00\x18ftypmp42" + b"\x00" * (64 * 1024 - 12)
        yield head
        for _ in range(400):  # 25 MiB if nobody stopped us
            sent[0] += 64 * 1024
            yield b"\x00" * (64 * 1024)

    boundary = "testboundary1234"
    resp = client.post(
        "/jobs",
        content=multipart_body(boundary, chunks()),
        headers={"Content-Type": f"multipart/form-data; boundary={boundary}"},
    )
    assert_error(resp, 413, "payload_too_large")
    assert sent[0] < 20 * MIB  # the server stopped reading long before the end


@pytest.mark.parametrize(
    "options, fragment",
    [
        ("{not json", "JSON"),
        ('["preview"]', "object"),
        ('{"preset": "ultra"}', "preset"),
        ('{"people": 0}', "people"),
        ('{"focal": -3}', "focal"),
        ('{"device": "tpu"}', "device"),
        ('{"landmark_model": "huge"}', "landmark_model"),
        ('{"init_from": "/etc"}', "init_from"),
        ('{"preset": "preview", "steps": 0}', "steps"),
        ('{"preset": "preview", "colour": "red"}', "colour"),
    ],
)
def test_bad_options(client: httpx.Client, small_mp4: Path, options: str, fragment: str) -> None:
    resp = create(client, small_mp4, options)
    assert_error(resp, 400, "invalid_options")
    assert fragment in resp.json()["error"]["message"]


def test_missing_video_field(client: httpx.Client) -> None:
    resp = client.post("/jobs", data={"options": "{}"}, files={"file": ("a.mp4", b"x")})
    assert_error(resp, 400, "invalid_request")
    resp = client.post("/jobs", data={"options": "{}"})
    assert resp.status_code in (415, 422) and resp.json()["error"]["code"]


def test_not_multipart(client: httpx.Client) -> None:
    assert_error(client.post("/jobs", json={"video": "x"}), 415, "unsupported_media_type")
    resp = client.post(
        "/jobs",
        content=b"--x\r\nbroken",
        headers={"Content-Type": "multipart/form-data; boundary=x"},
    )
    assert_error(resp, 400, "invalid_request")


def test_two_videos(client: httpx.Client, small_mp4: Path) -> None:
    data = small_mp4.read_bytes()
    resp = client.post("/jobs", files=[("video", ("a.mp4", data)), ("video", ("b.mp4", data))])
    assert_error(resp, 400, "invalid_request")
