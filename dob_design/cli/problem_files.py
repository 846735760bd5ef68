"""``dob-design init`` and ``check``: write a problem-file template, validate a problem file."""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import typer

from ..errors import InputError
from .common import check_writable, console, load_problem_option


class ExampleName(str, Enum):
    paper_2dof = "paper-2dof"
    planar_3link = "planar-3link"
    planar_3link_vertical = "planar-3link-vertical"
    ur5 = "ur5"
    panda = "panda"


def init(
    path: Path = typer.Argument(..., help="where to write the problem file (TOML)"),
    example: ExampleName = typer.Option("paper-2dof", help="which commented template to write"),
    force: bool = typer.Option(False, "--force", help="overwrite an existing file"),
):
    """Write a commented problem-file template (default: the paper's Section 4 example)."""
    from ..problem_file import example_toml

    if path.exists() and (path.is_dir() or not force):
        raise InputError("PATH", f"{path} is a directory" if path.is_dir() else
                         f"{path} exists; pass --force to overwrite it")
    check_writable("PATH", path)
    text = example_toml(example.value)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    console.print(f"wrote {path} ({example.value}); edit it, then run "
                  f"`dob-design check {path}`", markup=False, highlight=False)


def check(path: Path = typer.Argument(..., help="a problem file (TOML)")):
    """Validate a problem file and say what it describes."""
    from ..problem_file import describe

    problem = load_problem_option("PATH", path)
    console.print(describe(problem), markup=False, highlight=False, soft_wrap=True)
    console.print(f"{path}: ok", style="bold green", markup=False, highlight=False)


