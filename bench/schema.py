"""Readers for values that station and procedure files share: axes,
rotations, per-axis triples and matrices of quantities, bounded quantities,
names."""

from __future__ import annotations

import re

import numpy as np
from scipy.spatial.transform import Rotation

from analysis.kinematics import axis_vector
from common.names import label_problem, serial_problem
from common.units import ANGLE, Dim, parse_quantity
from common.yamlfile import Node

AXIS_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z", "x", "y", "z")


def read_axis(node: Node) -> np.ndarray:
    """A signed body or platform axis such as ``+x`` or ``-z``."""
    text = node.text().strip()
    try:
        return axis_vector(text)
    except ValueError:
        raise node.error(f"expected an axis such as +x, -y or +z, got {text!r}") from None


def read_rotation(node: Node) -> Rotation:
    """A mounting rotation taking body coordinates to the carrier's coordinates.

    Either where each body axis points, ``{x: +y, y: -x, z: +z}``, or Euler
    angles ``{sequence: ZYX, angles: [a, b, c]}`` (scipy's convention:
    upper case intrinsic, lower case extrinsic), or ``identity``.
    """
    if node.value == "identity":
        return Rotation.identity()
    if not node.is_mapping():
        raise node.error("expected 'identity', an axis map such as {x: +y, y: -x, z: +z}, or {sequence: ZYX, angles: [...]}")
    keys = set(node.keys())
    if keys <= {"x", "y", "z"}:
        node.mapping(["x", "y", "z"], required=["x", "y", "z"])
        columns = np.column_stack([read_axis(node[k]) for k in ("x", "y", "z")])
        if abs(np.linalg.det(columns) - 1.0) > 1e-9:
            raise node.error("the axis map must send x, y, z to three different axes forming a right-handed frame")
        return Rotation.from_matrix(columns)
    node.mapping(["sequence", "angles"], required=["sequence", "angles"])
    sequence = node["sequence"].text()
    angles = [a.si(ANGLE) for a in node["angles"].seq()]
    try:
        return Rotation.from_euler(sequence, angles)
    except ValueError as exc:
        raise node["sequence"].error(f"not a valid Euler sequence for {len(angles)} angle(s): {exc}") from None


def read_triple(node: Node, dim: Dim) -> np.ndarray:
    """Three per-axis values, or one value meaning the same for all three."""
    if node.is_sequence():
        items = node.seq()
        if len(items) != 3:
            raise node.error(f"expected one value or a list of three (x, y, z), got {len(items)} values")
        return np.array([item.si(dim) for item in items])
    return np.full(3, node.si(dim))


def read_matrix(node: Node, dim: Dim) -> np.ndarray:
    """A 3x3 matrix written as three rows of three quantities."""
    rows = node.seq()
    if len(rows) != 3 or any(not r.is_sequence() or len(r.seq()) != 3 for r in rows):
        raise node.error("expected three rows of three values")
    return np.array([[item.si(dim) for item in row.seq()] for row in rows])



IDENTIFIER_MAX = 32
_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_-]*")
IDENTIFIER_RULE = f"1 to {IDENTIFIER_MAX} characters: letters, digits, '_' and '-', starting with a letter"


def read_label(node: Node, what: str) -> str:
    """A display name (procedure, station): common.names' label rule, errors at the file's line."""
    text = node.text()
    problem = label_problem(text)
    if problem:
        raise node.error(f"{what} {text!r:.90} {problem}")
    return text


def read_serial(node: Node, what: str) -> str:
    """A DUT serial, which names files and folders: common.names' serial rule."""
    text = node.text()
    problem = serial_problem(text)
    if problem:
        raise node.error(f"{what} {text!r:.90} {problem}")
    return text


def read_identifier(node: Node, what: str) -> str:
    """An IMU or table axis name: procedures refer to it as a YAML key and run
    files use it as an HDF5 group name, so it is a plain identifier."""
    text = node.text()
    if len(text) > IDENTIFIER_MAX or not _IDENTIFIER.fullmatch(text):
        raise node.error(f"{what} {text!r:.90} is not a valid name; a name is {IDENTIFIER_RULE}")
    return text


def read_bounded(node: Node, dim: Dim, low: float, high: float, unit: str, above: bool = False) -> float:
    """A quantity in SI within [low, high] (``above``: strictly above ``low``);
    the error quotes the bounds in ``unit``, e.g. 'from -500 m to 10000 m'."""
    value = node.si(dim)
    if value > high or value < low or (above and value == low):
        f = parse_quantity(f"1 {unit}", dim).value
        span = f"above {low / f:g} {unit} and at most" if above else f"from {low / f:g} {unit} to"
        raise node.error(f"expected a value {span} {high / f:g} {unit}, got {node.text()!r}")
    return value
