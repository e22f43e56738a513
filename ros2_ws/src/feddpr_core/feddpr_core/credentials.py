"""Per-UAV upload credentials: HMAC-SHA256 signatures over what an upload claims (ROS-free).

The server accepts an upload for UAV j only when it is signed with UAV j's key, so a node
that knows the protocol but not the key cannot upload for a UAV. The signature covers

    (run id, UAV id, round, num_samples, param_checksum)

so it cannot be moved to another run, UAV or round, nor to other parameters or another
sample count; a second upload for the same round is refused as a duplicate. Keys are
32 random bytes per UAV (``secrets``), made by ``scripts/feddpr keys``:

- ``<dir>/server_keyring.json``: every UAV's key, for the server node (``keyring`` param);
- ``<dir>/uav_<j>.key``: UAV j's key alone, for the agent that flies it (``keys_dir``).

Both are written owner-only (0600). This lives beside ``hashing`` in ``feddpr_core``, the
package every other one imports, because agents sign and the server verifies.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
from pathlib import Path
from typing import Mapping

KEY_BYTES = 32
KEYRING_FILE = "server_keyring.json"
SIGNATURE_VERSION = "feddpr-upload-v1"


class CredentialError(ValueError):
    """A key file is missing, unreadable or malformed."""


def uav_key_file(keys_dir: str | Path, uav_id: int) -> Path:
    return Path(keys_dir) / f"uav_{int(uav_id)}.key"


def generate_keys(num_uavs: int) -> dict[int, bytes]:
    """Return a fresh random key for each UAV 1..num_uavs."""
    if num_uavs < 1:
        raise ValueError(f"num_uavs must be >= 1, got {num_uavs}")
    return {j: secrets.token_bytes(KEY_BYTES) for j in range(1, num_uavs + 1)}


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(path, 0o600)      # also when the file existed with wider permissions


def write_keys(keys_dir: str | Path, keys: Mapping[int, bytes]) -> Path:
    """Write the server keyring and one key file per UAV into ``keys_dir``; return the keyring."""
    keys_dir = Path(keys_dir)
    keys_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(keys_dir, 0o700)
    for uav_id, key in keys.items():
        _write_private(uav_key_file(keys_dir, uav_id), key.hex() + "\n")
    keyring = keys_dir / KEYRING_FILE
    _write_private(keyring, json.dumps(
        {"version": 1, "uav_keys": {str(j): k.hex() for j, k in sorted(keys.items())}},
        indent=1) + "\n")
    return keyring


def _key_from_hex(text: str, where: str) -> bytes:
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise CredentialError(f"{where}: not a hexadecimal key") from None
    if len(key) != KEY_BYTES:
        raise CredentialError(f"{where}: a key is {KEY_BYTES} bytes, this one {len(key)}")
    return key


def load_keyring(path: str | Path) -> dict[int, bytes]:
    """Return {UAV id: key} from a server keyring written by ``write_keys``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        entries = data["uav_keys"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise CredentialError(f"cannot read the keyring {path}: {error}") from None
    return {int(j): _key_from_hex(k, f"{path} (UAV {j})") for j, k in entries.items()}


def load_uav_key(keys_dir: str | Path, uav_id: int) -> bytes:
    """Return UAV ``uav_id``'s key from ``keys_dir/uav_<j>.key``."""
    path = uav_key_file(keys_dir, uav_id)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise CredentialError(f"no key for UAV {uav_id}: {error}") from None
    return _key_from_hex(text, str(path))


def upload_signature(key: bytes, run_id: str, uav_id: int, round_index: int,
                     num_samples: int, checksum: str) -> str:
    """Return the hex HMAC-SHA256 of the upload's claims under ``key``."""
    message = "\n".join([SIGNATURE_VERSION, run_id, str(int(uav_id)), str(int(round_index)),
                         str(int(num_samples)), checksum.lower()]).encode("utf-8")
    return hmac.new(key, message, hashlib.sha256).hexdigest()


def signature_valid(key: bytes, signature: str, run_id: str, uav_id: int, round_index: int,
                    num_samples: int, checksum: str) -> bool:
    """Return whether ``signature`` is the upload's signature under ``key`` (constant time)."""
    expected = upload_signature(key, run_id, uav_id, round_index, num_samples, checksum)
    return hmac.compare_digest(expected, str(signature).lower())
