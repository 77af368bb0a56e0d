"""A test tool: rewrite a dataset's manifests after editing its files by hand."""

from __future__ import annotations

from pathlib import Path


def reseal(root: Path) -> Path:
    """Rewrite every shard's manifest from the files as they are now.

    For tests that edit a dataset's Parquet files by hand to build a case: without it the
    manifests (rightly) reject the edited files.
    """
    from desim.dataset import MANIFEST_DIR, TABLES, code_version, manifest_for
    from scenarios.dataset import write_json

    for path in sorted((root / "runs").glob("*.parquet")):
        shard = path.stem
        blobs = {t: (root / t / f"{shard}.parquet").read_bytes()
                 for t in TABLES if (root / t / f"{shard}.parquet").is_file()}  # fmt: skip
        write_json(
            root / MANIFEST_DIR / f"{shard}.json", manifest_for(shard, blobs, code_version())
        )
    return root
