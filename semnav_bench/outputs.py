"""Where commands write: ``out/`` by default, committed artefacts only on request.

Every script and command of the project writes its pictures, models, records and reports under
an output folder: the one the user gives, else ``out/...`` relative to the working directory
(``/out/`` is git-ignored). Refreshing the committed artefacts of the checkout (``maps/pictures``,
``controllers/models``, ``results/...``) takes an explicit ``--update-committed``, so a default
run never writes over a file under version control.

Example:
    >>> from pathlib import Path
    >>> choose_output(None, default=Path("out/pictures"), committed="maps/pictures",
    ...               update_committed=False)
    PosixPath('out/pictures')
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

#: The source checkout (the folder holding ``semnav_env``, ``maps``, ``results``).
REPO_ROOT = Path(__file__).resolve().parents[1]

#: The default output folder, relative to the working directory.
OUT = Path("out")

UPDATE_HELP = "write into the checkout's committed {what} instead of out/ (refreshes them)"


def committed_path(relative: str | Path) -> Path:
    """``relative`` inside the source checkout, for ``--update-committed`` (an absolute path,
    e.g. one a script derives from its own ``__file__``, is taken as it is).

    Raises:
        FileNotFoundError: semnav runs from an installed wheel, not a checkout (there is nothing
            committed to refresh).
    """
    if Path(relative).is_absolute():
        return Path(relative)
    if not (REPO_ROOT / "pyproject.toml").is_file():
        raise FileNotFoundError(
            f"--update-committed needs a source checkout of semnav; {REPO_ROOT} is not one"
        )
    return REPO_ROOT / relative


def choose_output(
    given: Path | str | None, *, default: Path, committed: str | Path, update_committed: bool
) -> Path:
    """The output path: ``given``, else ``default`` (under ``out/``), or the committed path.

    Raises:
        ValueError: both a path and ``--update-committed`` were given (ambiguous).
    """
    if update_committed:
        if given is not None:
            raise ValueError("give either an output path or --update-committed, not both")
        return committed_path(committed)
    return Path(given) if given is not None else default


def add_update_flag(parser: argparse.ArgumentParser, what: str) -> None:
    """Add ``--update-committed`` (documented for ``what``) to ``parser``."""
    parser.add_argument(
        "--update-committed", action="store_true", help=UPDATE_HELP.format(what=what)
    )


def tracked_files(path: Path | str) -> list[str]:
    """Files under ``path`` that git tracks (empty outside a git checkout or without git)."""
    path = Path(path).resolve()
    folder = path if path.is_dir() else path.parent
    if not folder.exists():
        return []
    try:
        out = subprocess.run(
            ["git", "ls-files", "--", str(path)],
            cwd=folder,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return []
    return out.stdout.split() if out.returncode == 0 else []


def report_folder(results: Path | str, given: Path | str | None, *, update_committed: bool) -> Path:
    """Where ``semnav report RESULTS`` writes: ``given``; else ``RESULTS`` itself, unless git
    tracks files there (committed results), then ``out/RESULTS`` (``out/<name>`` for a folder
    outside the working directory); ``update_committed`` writes back into ``RESULTS``.

    Raises:
        ValueError: both ``given`` and ``update_committed``.
    """
    results = Path(results)
    if given is not None:
        if update_committed:
            raise ValueError("give either --out or --update-committed, not both")
        return Path(given)
    if update_committed or not tracked_files(results):
        return results
    try:
        relative = results.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        relative = Path(results.resolve().name)
    return OUT / relative
