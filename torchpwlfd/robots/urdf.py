"""URDF files as users have them: reading, quiet parsing, ``package://`` meshes for PyBullet.

Kinematics (pytorch-kinematics) needs only the joint tree; PyBullet also loads every mesh the
file names and refuses the whole file when one is missing. :func:`pybullet_urdf` therefore writes
mesh paths out in full (``package://NAME/REST`` looked up in ``package_dirs[NAME]``, then next to
the URDF) and drops the ``<visual>`` / ``<collision>`` elements whose mesh cannot be found, with one
warning that names them; the links left without collision geometry are reported.

The XML is handled with :mod:`xml.etree.ElementTree` (standard library); pytorch-kinematics'
bundled ``urdf_parser_py`` builds the kinematic tree.
"""

from __future__ import annotations

import contextlib
import logging
import os
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from typing import Iterator, Mapping

__all__ = ["read_urdf", "quiet_urdf_parser", "PyBulletURDF", "pybullet_urdf", "resolve_package_uri"]

logger = logging.getLogger(__name__)


def read_urdf(urdf_path: str | os.PathLike, name: str = "urdf_path") -> bytes:
    """The bytes of a URDF file.

    Raises:
        ValueError: the file does not exist, is a directory, or is not XML with a ``<robot>`` root.
    """
    path = os.fspath(urdf_path)
    if not os.path.isfile(path):
        raise ValueError(f"{name}: no URDF file at {path!r}")
    with open(path, "rb") as file:
        data = file.read()
    try:
        root = ElementTree.fromstring(data)
    except ElementTree.ParseError as error:
        raise ValueError(f"{name}: {path!r} is not valid XML ({error})") from error
    if root.tag != "robot":
        raise ValueError(f"{name}: {path!r} is not a URDF (root element <{root.tag}>, expected <robot>)")
    return data


@contextlib.contextmanager
def quiet_urdf_parser() -> Iterator[None]:
    """Route pytorch-kinematics' URDF parser messages (``Unknown tag "material"`` and the like,
    written to stderr by default) to this module's debug log while parsing."""
    from pytorch_kinematics.urdf_parser_py.xml_reflection import core

    previous = core.on_error
    core.on_error = lambda message: logger.debug("URDF parser: %s", message)
    try:
        yield
    finally:
        core.on_error = previous


def resolve_package_uri(filename: str, urdf_dir: str, package_dirs: Mapping[str, str] | None) -> str | None:
    """An existing file for a mesh reference, or None.

    ``package://NAME/REST`` is looked up as ``package_dirs[NAME]/REST``, then relative to the URDF
    (``urdf_dir/NAME/REST``, ``urdf_dir/REST``, ``urdf_dir/../NAME/REST`` for a ROS package whose
    URDF sits in ``NAME/urdf/``); ``file://`` and plain paths are taken relative to the URDF.
    """
    candidates: list[str] = []
    if filename.startswith("package://"):
        rest = filename[len("package://") :]
        package, _, inside = rest.partition("/")
        if package_dirs and package in package_dirs:
            candidates.append(os.path.join(os.fspath(package_dirs[package]), inside))
        candidates += [
            os.path.join(urdf_dir, rest),
            os.path.join(urdf_dir, inside),
            os.path.join(urdf_dir, os.pardir, rest),
        ]
    else:
        path = filename[len("file://") :] if filename.startswith("file://") else filename
        candidates.append(path if os.path.isabs(path) else os.path.join(urdf_dir, path))
    for candidate in candidates:
        if os.path.isfile(candidate):
            return os.path.abspath(candidate)
    return None


@dataclass(frozen=True)
class PyBulletURDF:
    """A URDF prepared for PyBullet.

    Attributes:
        text: the URDF with mesh paths made absolute and unresolvable meshes dropped, or None when
            the original file loads as it is.
        missing_meshes: mesh references that could not be found (dropped).
        links_without_collision: links that have no collision geometry left.
    """

    text: str | None
    missing_meshes: tuple[str, ...]
    links_without_collision: tuple[str, ...]


def pybullet_urdf(
    urdf_path: str | os.PathLike, package_dirs: Mapping[str, str] | None = None, *, warn: bool = True
) -> PyBulletURDF:
    """Resolve the meshes of a URDF for PyBullet (see the module docstring).

    Args:
        urdf_path: the URDF file.
        package_dirs: ``{package name: directory}`` for ``package://`` URIs.
        warn: log one warning naming the dropped meshes.

    Returns:
        :class:`PyBulletURDF`.
    """
    path = os.path.abspath(os.fspath(urdf_path))
    urdf_dir = os.path.dirname(path)
    root = ElementTree.fromstring(read_urdf(path))
    missing: list[str] = []
    changed = False
    for link in root.iter("link"):
        for kind in ("visual", "collision"):
            for element in list(link.findall(kind)):
                mesh = element.find("geometry/mesh")
                if mesh is None:
                    continue
                filename = mesh.get("filename", "")
                resolved = resolve_package_uri(filename, urdf_dir, package_dirs)
                if resolved is None:
                    missing.append(filename)
                    link.remove(element)
                    changed = True
                elif resolved != filename:
                    mesh.set("filename", resolved)
                    changed = True
    without = tuple(link.get("name", "") for link in root.iter("link") if link.find("collision") is None)
    missing_unique = tuple(dict.fromkeys(missing))
    if missing_unique and warn:
        logger.warning(
            "%s: %d mesh file(s) not found, dropped for PyBullet (kinematics does not need them; pass "
            "package_dirs={name: directory} to resolve package:// URIs): %s",
            os.path.basename(path),
            len(missing_unique),
            ", ".join(missing_unique),
        )
    text = ElementTree.tostring(root, encoding="unicode") if changed else None
    return PyBulletURDF(text, missing_unique, without)
