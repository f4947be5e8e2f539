"""Submissions on the site: which runs came from a bundle, the badge naming the plugin's
distribution and version, a link to the bundle (copied into the site as ``bundles/NAME.json``)
and whether the bundle was **verified by rerun**.

The verified record (``leaderboard build --verified FILE``) is a text file with one bundle
content hash (the bundle's ``content_hash``, 64 hex characters) per line; anything after the hash
on a line (a file name) and lines starting with ``#`` are ignored. CI appends a bundle's hash
when ``uncle-bench verify-bundle BUNDLE --rerun`` reproduced it::

    uncle-bench verify-bundle B.json --rerun && \\
        python -c "import json, sys; b = sys.argv[1]; print(json.load(open(b))['content_hash'], b)" \\
        B.json >> leaderboard/verified.txt

``verify-bundle --rerun`` reruns a bundle's ``smoke``, ``quick`` and custom runs, not its
``paper`` runs, so only the rerunnable runs of a listed bundle are marked "verified by rerun";
its other runs keep the plain badge.
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping

from uncle_bench.engine.verify import NOT_RUNNABLE_PRESETS
from uncle_bench.reporting.site.data import LeaderboardError, SiteRun, page_name

__all__ = ["BundleFile", "Submission", "copy_bundles", "index_bundles",
           "load_verified", "submission_of"]

_HASH = re.compile(r"[0-9a-f]{64}")


def load_verified(path: str | Path) -> frozenset[str]:
    """The content hashes listed in the verified record ``path`` (module docstring).

    :raises LeaderboardError: the file is missing or a line does not start with a hash."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise LeaderboardError(f"--verified {path}: cannot be read ({exc})") from None
    out = set()
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        token = line.split()[0].lower()
        if not _HASH.fullmatch(token):
            raise LeaderboardError(f"--verified {path} line {number}: expected a bundle content "
                                   f"hash (64 hex characters), got {token[:70]!r}")
        out.add(token)
    return frozenset(out)


@dataclass(frozen=True)
class BundleFile:
    """A bundle file under the bundles folder: its path, where the site puts its copy
    (``bundles/...``), its content hash and the plugin it names."""

    path: Path
    href: str
    content_hash: str | None
    distribution: str | None
    version: str | None


def index_bundles(folder: str | Path, runs: Iterable[SiteRun] = ()) -> dict[str, BundleFile]:
    """``{run id: BundleFile}`` for the bundle runs of ``runs``, from what
    :func:`uncle_bench.results.bundle.scan_bundles` recorded in each accepted run's row
    (``bundle_file``, ``bundle_hash``, ``submission``): no bundle file is read a second time, so a
    refused bundle (too large, too deep) is never opened here. ``folder`` is the bundles folder
    (or the one bundle file) the runs were read from: the copy's path under ``bundles/`` keeps the
    file's place below it."""
    root = Path(folder)
    out: dict[str, BundleFile] = {}
    for run in runs:
        if not run.source.startswith("bundle "):
            continue
        file = run.run.get("bundle_file")
        if not file or not Path(file).is_file():
            continue
        path = Path(file)
        try:
            relative = path.relative_to(root).as_posix() if root.is_dir() else path.name
        except ValueError:
            relative = path.name
        plugin = run.run.get("submission") or {}
        digest = run.run.get("bundle_hash")
        out[run.id] = BundleFile(path, f"bundles/{page_name(relative)}",
                                 digest if isinstance(digest, str) else None,
                                 plugin.get("distribution"), plugin.get("version"))
    return out


def copy_bundles(index: Mapping[str, BundleFile], runs: list[SiteRun], out: Path) -> None:
    """Copy the bundle of every bundle run in ``runs`` to ``out / bundle.href``."""
    for run in runs:
        bundle = index.get(run.id)
        if bundle is None or not run.source.startswith("bundle"):
            continue
        target = out / bundle.href
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(bundle.path, target)


@dataclass(frozen=True)
class Submission:
    """How the site marks a run that came from a bundle."""

    distribution: str
    version: str
    bundle: str
    #: the site-relative path of the bundle's copy (``None``: not copied)
    href: str | None = None
    content_hash: str | None = None
    verified: bool = False

    @property
    def badge(self) -> str:
        """``uncle-bench-mas 0.1.0``."""
        return f"{self.distribution} {self.version}"


def submission_of(run: SiteRun, index: Mapping[str, BundleFile] | None = None,
                  verified: frozenset[str] = frozenset()) -> Submission | None:
    """The :class:`Submission` of a run that came from a bundle, else ``None``: the plugin from
    the run row's ``submission`` (or the bundle file), "verified by rerun" when the bundle's
    content hash is in ``verified`` and the run's preset is one ``verify-bundle --rerun`` reruns
    (any but :data:`uncle_bench.engine.verify.NOT_RUNNABLE_PRESETS`)."""
    if not run.source.startswith("bundle"):
        return None
    bundle = (index or {}).get(run.id)
    named = run.run.get("submission") if isinstance(run.run.get("submission"), dict) else {}
    distribution = named.get("distribution") or (bundle.distribution if bundle else None)
    version = named.get("version") or (bundle.version if bundle else None)
    digest = bundle.content_hash if bundle else None
    return Submission(
        distribution=str(distribution or "unknown distribution"),
        version=str(version or "?"),
        bundle=bundle.path.name if bundle else run.source.removeprefix("bundle ").strip(),
        href=bundle.href if bundle else None,
        content_hash=digest,
        verified=bool(digest and digest in verified
                      and run.run.get("preset") not in NOT_RUNNABLE_PRESETS),
    )
