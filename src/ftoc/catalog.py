"""The scenarios, studies and tuning files shipped inside the package, found by name from
any folder.

``ftoc simulate paper_reproduction`` and ``load_scenario("paper_reproduction")`` read
``ftoc/scenarios/paper_reproduction.toml`` of the installed package; ``ftoc study run quick``
reads ``ftoc/studies/shipped/quick.toml``; ``ftoc tune payload`` reads
``ftoc/tuning/shipped/payload.toml``; ``ftoc scenarios`` lists all three (:func:`shipped`,
:func:`shipped_studies`, :func:`shipped_tunings`).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

__all__ = ["ShippedScenario", "shipped", "find", "shipped_studies", "find_study",
           "shipped_tunings", "find_tuning", "resolve"]


@dataclass(frozen=True)
class ShippedScenario:
    """A scenario file shipped with ftoc.

    Attributes
    ----------
    name : str
        What to pass to ``ftoc simulate`` or :func:`ftoc.load_scenario` (the file's stem).
    path : Path
        The file inside the installed package.
    summary : str
        The first sentence of the file's leading comment.
    needs : str or None
        The extra the scenario needs (``"urdf"`` for a URDF robot), or None.
    """

    name: str
    path: Path
    summary: str
    needs: str | None


def _folder() -> Path:
    return Path(str(resources.files("ftoc") / "scenarios"))


def _study_folder() -> Path:
    return Path(str(resources.files("ftoc") / "studies" / "shipped"))


def _tuning_folder() -> Path:
    return Path(str(resources.files("ftoc") / "tuning" / "shipped"))


def _summary(text: str) -> str:
    lines = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        body = line.lstrip("#").strip()
        if not body:
            break
        lines.append(body)
    para = " ".join(lines)
    ends = [i for i in (para.find(". "), para.find("? ")) if i >= 0]
    para = para[:min(ends) + 1] if ends else para
    return para[:-1] + "." if para.endswith(":") else para


def shipped() -> dict[str, ShippedScenario]:
    """The shipped scenarios by name, sorted by name."""
    out = {}
    for p in sorted(_folder().glob("*.toml")):
        text = p.read_text(encoding="utf-8")
        needs = "urdf" if any(line.replace(" ", "").startswith('type="urdf"')
                              for line in text.splitlines()) else None
        out[p.stem] = ShippedScenario(p.stem, p, _summary(text), needs)
    return out


def find(name: str) -> Path | None:
    """The file of the shipped scenario ``name`` (with or without ``.toml``), or None."""
    return _find(_folder(), name)


def _listing(folder: Path, needs: str) -> dict[str, ShippedScenario]:
    return {p.stem: ShippedScenario(p.stem, p, _summary(p.read_text(encoding="utf-8")), needs)
            for p in sorted(folder.glob("*.toml"))}


def shipped_studies() -> dict[str, ShippedScenario]:
    """The shipped study files by name, sorted by name (``needs`` is ``"studies"``)."""
    return _listing(_study_folder(), "studies")


def find_study(name: str) -> Path | None:
    """The file of the shipped study ``name`` (with or without ``.toml``), or None."""
    return _find(_study_folder(), name)


def shipped_tunings() -> dict[str, ShippedScenario]:
    """The shipped tuning files by name, sorted by name (``needs`` is ``"tuning"``)."""
    return _listing(_tuning_folder(), "tuning")


def find_tuning(name: str) -> Path | None:
    """The file of the shipped tuning ``name`` (with or without ``.toml``), or None."""
    return _find(_tuning_folder(), name)


def _find(folder: Path, name: str) -> Path | None:
    stem = name[:-5] if name.endswith(".toml") else name
    if not stem or "/" in stem or "\\" in stem:
        return None
    p = folder / f"{stem}.toml"
    return p if p.is_file() else None


def resolve(path: str | Path) -> Path:
    """The file to read for ``path``: itself if it exists, else the shipped scenario of that name.

    Raises
    ------
    FileNotFoundError
        If ``path`` is neither an existing file or folder nor a shipped scenario's name; the
        message lists the shipped names.
    """
    p = Path(path)
    if p.exists():
        return p
    found = find(str(path))
    if found is not None:
        return found
    names = ", ".join(shipped())
    raise FileNotFoundError(2, f"no such file, and no shipped scenario of that name (shipped: "
                               f"{names}; `ftoc scenarios` lists them)", str(path))
