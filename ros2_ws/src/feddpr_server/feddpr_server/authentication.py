"""Who may upload: the run id and the per-UAV signatures the server node checks (ROS-free).

``UploadAuthenticator.refusal`` is asked for every upload chunk before it is assembled. It
refuses an upload made for another run (``foreign_run``), and, where the server holds a
keyring (``scripts/feddpr keys``), one that is not signed (``unsigned``) or not signed with
that UAV's key over exactly what it claims (``bad_signature``). A second upload for a
round is a ``duplicate_upload`` (RoundState), so a captured upload cannot be replayed.
"""

from __future__ import annotations

from typing import Mapping

from feddpr_core.credentials import signature_valid

from .rounds import Refusal


class UploadAuthenticator:
    """The run id and, optionally, every UAV's key (1-based ids)."""

    def __init__(self, run_id: str, keyring: Mapping[int, bytes] | None = None):
        self.run_id = run_id
        self.keyring = dict(keyring) if keyring is not None else None

    @property
    def signed(self) -> bool:
        return self.keyring is not None

    def refusal(self, uav_id: int, run_id: str, round_index: int, num_samples: int,
                checksum: str, signature: str) -> str | None:
        """Return why the upload is refused, or None when it may go on to RoundState."""
        if run_id and run_id != self.run_id:
            return (f"{Refusal.FOREIGN_RUN}: the upload is for run {run_id}, this server runs "
                    f"{self.run_id}")
        if self.keyring is None:
            return None
        if not run_id or not signature:
            return (f"{Refusal.UNSIGNED}: this server accepts only signed uploads (run_id and "
                    f"signature; scripts/feddpr keys)")
        key = self.keyring.get(int(uav_id))
        if key is None or not signature_valid(key, signature, run_id, uav_id, round_index,
                                              num_samples, checksum):
            return (f"{Refusal.BAD_SIGNATURE}: the signature is not UAV {uav_id}'s over this "
                    "run, round, sample count and checksum")
        return None
