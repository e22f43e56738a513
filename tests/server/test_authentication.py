"""Per-UAV upload keys, signatures and the run id (credentials.py, authentication.py)."""
import os
import stat

import pytest

from feddpr_server.authentication import UploadAuthenticator
from feddpr_server.checkpoint import RunPaths
from feddpr_core.credentials import (KEYRING_FILE, CredentialError, generate_keys, load_keyring,
                                     load_uav_key, upload_signature, write_keys)

CHECKSUM = "ab" * 32


def test_keys_round_trip_through_owner_only_files(tmp_path):
    keys = generate_keys(3)
    assert len(set(keys.values())) == 3 and all(len(k) == 32 for k in keys.values())
    keyring = write_keys(tmp_path / "keys", keys)
    assert keyring == tmp_path / "keys" / KEYRING_FILE
    assert load_keyring(keyring) == keys
    assert load_uav_key(tmp_path / "keys", 2) == keys[2]
    for path in (tmp_path / "keys").iterdir():
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600, path
    with pytest.raises(CredentialError, match="no key for UAV 4"):
        load_uav_key(tmp_path / "keys", 4)
    (tmp_path / "keys" / "uav_1.key").write_text("00ff\n")
    with pytest.raises(CredentialError, match="32 bytes"):
        load_uav_key(tmp_path / "keys", 1)


def test_a_signature_binds_run_uav_round_samples_and_checksum():
    keys = generate_keys(2)
    auth = UploadAuthenticator("0123456789abcdef", keys)
    claims = ("0123456789abcdef", 1, 7, 450, CHECKSUM)
    good = upload_signature(keys[1], *claims)
    assert auth.refusal(1, claims[0], 7, 450, CHECKSUM, good) is None
    assert auth.refusal(1, claims[0], 7, 450, CHECKSUM.upper(), good) is None
    changed = {"another UAV": (2, claims[0], 7, 450, CHECKSUM),
               "another round": (1, claims[0], 8, 450, CHECKSUM),
               "another count": (1, claims[0], 7, 451, CHECKSUM),
               "other parameters": (1, claims[0], 7, 450, "cd" * 32)}
    for what, (uav, run_id, round_index, samples, checksum) in changed.items():
        reason = auth.refusal(uav, run_id, round_index, samples, checksum, good)
        assert reason.startswith("bad_signature"), what
    signed_by_uav2 = upload_signature(keys[2], *claims)
    assert auth.refusal(1, claims[0], 7, 450, CHECKSUM, signed_by_uav2).startswith(
        "bad_signature")
    assert auth.refusal(1, claims[0], 7, 450, CHECKSUM, "").startswith("unsigned")
    assert auth.refusal(1, "", 7, 450, CHECKSUM, good).startswith("unsigned")
    # a signature made for another run is refused as such, before its signature is read
    other = upload_signature(keys[1], "fedcba9876543210", 1, 7, 450, CHECKSUM)
    assert auth.refusal(1, "fedcba9876543210", 7, 450, CHECKSUM, other).startswith(
        "foreign_run")


def test_without_a_keyring_only_the_run_id_is_checked():
    auth = UploadAuthenticator("0123456789abcdef")
    assert not auth.signed
    assert auth.refusal(1, "", 0, 10, CHECKSUM, "") is None          # a request made by hand
    assert auth.refusal(1, "0123456789abcdef", 0, 10, CHECKSUM, "") is None
    assert auth.refusal(1, "1111111111111111", 0, 10, CHECKSUM, "").startswith("foreign_run")


def test_a_resumed_run_keeps_its_id_and_a_fresh_one_gets_a_new_id(tmp_path):
    paths = RunPaths(tmp_path)
    first = paths.run_identity(keep=True)
    assert len(first) == 16 and paths.run_id.read_text().strip() == first
    assert paths.run_identity(keep=True) == first
    assert paths.run_identity(keep=False) != first
