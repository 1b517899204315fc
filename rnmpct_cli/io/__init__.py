"""Files: the design artifact (HDF5), its comparison, content digests and atomic writes."""

from .artifact import SCHEMA_VERSION, load_design, save_design
from .atomic import atomic_path, check_output, file_sha256, lock_path, output_lock
from .diff import diff_artifacts
from .digest import DigestCheck, DigestStatus, check_digest, verify_digest, write_digest

__all__ = [
    "SCHEMA_VERSION",
    "DigestCheck",
    "DigestStatus",
    "atomic_path",
    "check_digest",
    "check_output",
    "diff_artifacts",
    "file_sha256",
    "load_design",
    "lock_path",
    "output_lock",
    "save_design",
    "verify_digest",
    "write_digest",
]
