"""BlazePose model files, extracted from pinned registry packages (PyPI and npm).

:func:`fetch_blazepose` downloads ``mediapipe-0.10.21-cp311-cp311-manylinux_2_28_x86_64.whl``
(through the PyPI JSON API, or ``pip download`` as a fallback that honours pip's mirror
configuration), checks the wheel's sha256, reads only the two ``.tflite`` members and the
wheel's Apache-2.0 licence out of the zip (no code from the wheel is installed or run), checks
each extracted file's sha256, and stores them under ``<asset_dir>/blazepose/``. The wheel is
the same on every platform that runs this code: it is only unzipped.

:func:`model_paths` returns the stored files and raises ``MultiplyError("missing_asset")``
naming ``multiply assets fetch`` when they are absent or damaged.

The *heavy* landmark model is not in the wheel. :func:`fetch_blazepose_heavy` takes it from the
npm package ``@mediapipe/pose`` (same I/O as the full model; its ``pose_landmark_full.tflite``
is byte-identical to the wheel's): the pinned tarball (registry JSON, or ``npm pack`` as a
fallback that honours npm's registry configuration) is checked by sha256 and only
``package/pose_landmark_heavy.tflite`` is read out of it, into ``<asset_dir>/blazepose-heavy/``.
It is an option, not the default (docs/perception.md, *Landmark model*): on the synthetic hugs
it found every half-visible person where the full model lost one for most of a clip, but on
the real clips it made a spurious track and cost 2-3x the time per frame, and the raw 3-person
hug's reconstruction got worse in camera space.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import urllib.request
import zipfile
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urljoin

from multiply.evaluation.lpips import default_asset_dir
from multiply.fetch import download, first_route, sha256_file
from multiply.progress import MultiplyError

__all__ = [
    "BLAZEPOSE_FILES",
    "HEAVY_FILES",
    "LANDMARK_MODELS",
    "POSE_NPM_TARBALL",
    "POSE_NPM_TARBALL_SHA256",
    "POSE_NPM_VERSION",
    "MEDIAPIPE_VERSION",
    "MEDIAPIPE_WHEEL",
    "MEDIAPIPE_WHEEL_SHA256",
    "BlazePoseModels",
    "blazepose_dir",
    "fetch_blazepose",
    "fetch_blazepose_heavy",
    "heavy_dir",
    "model_paths",
]

MEDIAPIPE_VERSION = "0.10.21"
MEDIAPIPE_WHEEL = f"mediapipe-{MEDIAPIPE_VERSION}-cp311-cp311-manylinux_2_28_x86_64.whl"
MEDIAPIPE_WHEEL_SHA256 = "05dc4a9e593655a79558d05d6227d31018c2537a4bd3362b51e230cf22aecfe3"
SUBDIR = "blazepose"
# stored name -> (member of the wheel, sha256 of the member)
BLAZEPOSE_FILES: dict[str, tuple[str, str]] = {
    "pose_detection.tflite": (
        "mediapipe/modules/pose_detection/pose_detection.tflite",
        "9ba9dd3d42efaaba86b4ff0122b06f29c4122e756b329d89dca1e297fd8f866c",
    ),
    "pose_landmark_full.tflite": (
        "mediapipe/modules/pose_landmark/pose_landmark_full.tflite",
        "e9a5c5cb17f736fafd4c2ec1da3b3d331d6edbe8a0d32395855aeb2cdfd64b9f",
    ),
}
_LICENSE_MEMBER = f"mediapipe-{MEDIAPIPE_VERSION}.dist-info/LICENSE"

POSE_NPM_VERSION = "0.5.1675469404"
POSE_NPM_TARBALL = f"pose-{POSE_NPM_VERSION}.tgz"
POSE_NPM_TARBALL_SHA256 = "8bb349a7b3a3ba699df23be804ddd3b3eab810b50b15406894be257859388a84"
HEAVY_SUBDIR = "blazepose-heavy"
# stored name -> (member of the npm tarball, sha256 of the member)
HEAVY_FILES: dict[str, tuple[str, str]] = {
    "pose_landmark_heavy.tflite": (
        "package/pose_landmark_heavy.tflite",
        "59e42d71bcd44cbdbabc419f0ff76686595fd265419566bd4009ef703ea8e1fe",
    ),
}
_NPM_JSON = f"https://registry.npmjs.org/@mediapipe/pose/{POSE_NPM_VERSION}"
# Which landmark model a run uses (BlazePoseConfig.landmark_model) -> (subdir, stored name).
LANDMARK_MODELS: dict[str, tuple[str, str]] = {
    "full": (SUBDIR, "pose_landmark_full.tflite"),
    "heavy": (HEAVY_SUBDIR, "pose_landmark_heavy.tflite"),
}
_PYPI_JSON = (
    f"https://pypi.org/pypi/mediapipe/{MEDIAPIPE_VERSION}/json",
    "https://pypi.org/pypi/mediapipe/json",
)
_FETCH = "run `multiply assets fetch`"
_SOURCE = """\
BlazePose models (pose detector and the 'full' pose landmark model) by Google, extracted by
multiply from the PyPI wheel {wheel} (mediapipe {version}, sha256 {sha}).
Licence: Apache License 2.0; the wheel's LICENSE file is kept beside this file as LICENSE.txt.
Model card: "BlazePose GHUM 3D" (MediaPipe). Members:
{members}
"""
_HEAVY_SOURCE = """\
BlazePose 'heavy' pose landmark model by Google, extracted by multiply from the npm package
@mediapipe/pose@{version} (tarball {tarball}, sha256 {sha}).
Licence: Apache License 2.0 (the package's package.json, kept beside this file, says
"license": "{licence}"; the same licence text is stored with the 'blazepose' asset).
Member:
{members}
"""


@dataclass(frozen=True)
class BlazePoseModels:
    """Paths of the stored BlazePose detector and the chosen landmark model."""

    detector: Path
    landmark: Path


def blazepose_dir(asset_dir: Path | None = None) -> Path:
    """``<asset_dir>/blazepose`` (default asset dir: ``$MULTIPLY_HOME/assets``)."""
    return Path(asset_dir or default_asset_dir()) / SUBDIR


def heavy_dir(asset_dir: Path | None = None) -> Path:
    """``<asset_dir>/blazepose-heavy``: the heavy landmark model from npm."""
    return Path(asset_dir or default_asset_dir()) / HEAVY_SUBDIR


def _sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _valid(directory: Path) -> bool:
    files = [directory / name for name in BLAZEPOSE_FILES]
    if not all(f.is_file() for f in files) or not (directory / "LICENSE.txt").is_file():
        return False
    return all(sha256_file(directory / n) == sha for n, (_, sha) in BLAZEPOSE_FILES.items())


def _heavy_valid(directory: Path) -> bool:
    return all((directory / n).is_file() and sha256_file(directory / n) == sha for n, (_, sha) in HEAVY_FILES.items())


def model_paths(asset_dir: Path | None = None, *, landmark: str = "full", verify: bool = False) -> BlazePoseModels:
    """The stored detector and ``landmark`` model (``full`` or ``heavy``); ``missing_asset`` if
    absent (or, with ``verify``, damaged), ``invalid_options`` for another model name."""
    if landmark not in LANDMARK_MODELS:
        raise MultiplyError("invalid_options", f"unknown landmark model {landmark!r}; use one of {sorted(LANDMARK_MODELS)}")
    base = Path(asset_dir or default_asset_dir())
    d = blazepose_dir(asset_dir)
    subdir, name = LANDMARK_MODELS[landmark]
    det, lmk = d / "pose_detection.tflite", base / subdir / name
    if not (det.is_file() and lmk.is_file()):
        missing = ", ".join(str(p) for p in (det, lmk) if not p.is_file())
        raise MultiplyError("missing_asset", f"BlazePose model files not found ({missing}); {_FETCH}")
    if verify and not (_valid(d) and (landmark != "heavy" or _heavy_valid(base / subdir))):
        raise MultiplyError("missing_asset", f"BlazePose models in {base} fail their sha256 check; {_FETCH}")
    return BlazePoseModels(det, lmk)


def _download_json_api(dest: Path, timeout: float) -> Path:
    """Find the wheel's URL in the PyPI JSON API and download it (nothing is run)."""
    errors = []
    for api in _PYPI_JSON:
        try:
            with urllib.request.urlopen(api, timeout=timeout) as resp:
                info = json.load(resp)
        except Exception as exc:  # noqa: BLE001 - try the next endpoint
            errors.append(f"{api}: {exc}")
            continue
        files = info.get("urls", []) if "releases" not in info else info["releases"].get(MEDIAPIPE_VERSION, [])
        urls = [urljoin(api, f["url"]) for f in files if f.get("filename") == MEDIAPIPE_WHEEL]
        if urls:
            return download(urls[0], dest / MEDIAPIPE_WHEEL, timeout)
        errors.append(f"{api}: lists no {MEDIAPIPE_WHEEL}")
    raise ConnectionError("; ".join(errors))


def _download_pip(dest: Path, timeout: float) -> Path:
    """``pip download`` of the pinned wheel, hash-checked by pip (no install, no deps)."""
    req = dest / "requirements.txt"
    req.write_text(f"mediapipe=={MEDIAPIPE_VERSION} --hash=sha256:{MEDIAPIPE_WHEEL_SHA256}\n")
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary", ":all:",
           "--platform", "manylinux_2_28_x86_64", "--python-version", "3.11",
           "--implementation", "cp", "--abi", "cp311", "--require-hashes", "-q",
           "-r", str(req), "-d", str(dest)]  # fmt: skip
    subprocess.run(cmd, check=True, timeout=timeout, capture_output=True)
    return dest / MEDIAPIPE_WHEEL


def _obtain_wheel(dest: Path, wheel: Path | None, timeout: float) -> Path:
    if wheel is not None:
        return Path(wheel)
    return first_route(dest, MEDIAPIPE_WHEEL, (_download_json_api, _download_pip), timeout)


def _extract(wheel: Path, target: Path, tmp: Path) -> None:
    """Read only the pinned members out of the wheel; check each; move them into ``target``."""
    staged: dict[str, Path] = {}
    with zipfile.ZipFile(wheel) as zf:
        for name, (member, sha) in BLAZEPOSE_FILES.items():
            data = zf.read(member)
            if _sha256_bytes(data) != sha:
                raise ValueError(f"{wheel}:{member} has sha256 {_sha256_bytes(data)}, expected {sha}")
            staged[name] = tmp / name
            staged[name].write_bytes(data)
        licence = zf.read(_LICENSE_MEMBER)
    target.mkdir(parents=True, exist_ok=True)
    (target / "LICENSE.txt").write_bytes(licence)
    members = "\n".join(f"  {m}  sha256 {s}" for m, s in BLAZEPOSE_FILES.values())
    (target / "SOURCE.txt").write_text(
        _SOURCE.format(wheel=MEDIAPIPE_WHEEL, version=MEDIAPIPE_VERSION, sha=MEDIAPIPE_WHEEL_SHA256, members=members)
    )
    for name, path in staged.items():
        os.replace(path, target / name)


def fetch_blazepose(
    asset_dir: Path | None = None, *, wheel: Path | None = None, timeout: float = 300.0
) -> Path:
    """Download, verify and extract the BlazePose models; return their directory.

    Valid files already present are kept. ``wheel`` may name an already downloaded copy of the
    pinned wheel (offline installs); its sha256 is checked all the same. Raises
    ``ConnectionError`` when PyPI cannot be reached and ``ValueError`` on a hash mismatch.
    """
    target = blazepose_dir(asset_dir)
    if _valid(target):
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        path = _obtain_wheel(Path(tmp), wheel, timeout)
        digest = sha256_file(path)
        if digest != MEDIAPIPE_WHEEL_SHA256:
            raise ValueError(f"{path} has sha256 {digest}, expected {MEDIAPIPE_WHEEL_SHA256}")
        _extract(path, target, Path(tmp))
    return target


def _download_npm_json(dest: Path, timeout: float) -> Path:
    """Find the tarball's URL in the npm registry's JSON and download it (nothing is run)."""
    with urllib.request.urlopen(_NPM_JSON, timeout=timeout) as resp:
        info = json.load(resp)
    return download(info["dist"]["tarball"], dest / POSE_NPM_TARBALL, timeout)


def _download_npm_pack(dest: Path, timeout: float) -> Path:
    """``npm pack`` of the pinned version (npm's own registry settings; no install, no scripts)."""
    cmd = ["npm", "pack", f"@mediapipe/pose@{POSE_NPM_VERSION}", "--pack-destination", str(dest), "--silent"]
    subprocess.run(cmd, check=True, timeout=timeout, capture_output=True)
    packed = dest / f"mediapipe-pose-{POSE_NPM_VERSION}.tgz"  # npm's name for a scoped package
    if packed.is_file():
        os.replace(packed, dest / POSE_NPM_TARBALL)
    return dest / POSE_NPM_TARBALL


def _extract_heavy(tarball: Path, target: Path, tmp: Path) -> None:
    """Read only the pinned member (and package.json, the licence record) out of the tarball."""
    staged: dict[str, Path] = {}
    with tarfile.open(tarball, "r:gz") as tf:
        for name, (member, sha) in HEAVY_FILES.items():
            fh = tf.extractfile(member)
            data = fh.read() if fh is not None else b""
            if _sha256_bytes(data) != sha:
                raise ValueError(f"{tarball}:{member} has sha256 {_sha256_bytes(data)}, expected {sha}")
            staged[name] = tmp / name
            staged[name].write_bytes(data)
        fh = tf.extractfile("package/package.json")
        package_json = fh.read() if fh is not None else b"{}"
    licence = json.loads(package_json).get("license", "unknown")
    target.mkdir(parents=True, exist_ok=True)
    (target / "package.json").write_bytes(package_json)
    members = "\n".join(f"  {m}  sha256 {s}" for m, s in HEAVY_FILES.values())
    (target / "SOURCE.txt").write_text(_HEAVY_SOURCE.format(
        version=POSE_NPM_VERSION, tarball=POSE_NPM_TARBALL, sha=POSE_NPM_TARBALL_SHA256, licence=licence, members=members))
    for name, path in staged.items():
        os.replace(path, target / name)


def fetch_blazepose_heavy(
    asset_dir: Path | None = None, *, tarball: Path | None = None, timeout: float = 300.0
) -> Path:
    """Download, verify and extract the heavy landmark model; return its directory.

    As :func:`fetch_blazepose`: valid files are kept; ``tarball`` may name an already downloaded
    copy of the pinned npm tarball (checked all the same); ``ConnectionError`` when the registry
    cannot be reached, ``ValueError`` on a hash mismatch.
    """
    target = heavy_dir(asset_dir)
    if _heavy_valid(target):
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        path = Path(tarball) if tarball is not None else first_route(
            Path(tmp), POSE_NPM_TARBALL, (_download_npm_json, _download_npm_pack), timeout)
        digest = sha256_file(path)
        if digest != POSE_NPM_TARBALL_SHA256:
            raise ValueError(f"{path} has sha256 {digest}, expected {POSE_NPM_TARBALL_SHA256}")
        _extract_heavy(path, target, Path(tmp))
    return target
