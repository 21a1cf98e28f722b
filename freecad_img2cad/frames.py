"""Rotations and sketch-plane frames, standard library only.

A sketch plane's orientation is stored as FreeCAD's yaw, pitch, roll in degrees
(R = Rz(yaw) · Ry(pitch) · Rx(roll)), so the spreadsheet cells bound to a sketch
placement hold exactly the numbers of the program. The columns of R are the
plane's local x axis, local y axis and normal.
"""

import functools
import math

Vector = tuple  # (x, y, z)
Matrix = tuple  # three rows of three floats


def rot_x(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return ((1.0, 0.0, 0.0), (0.0, c, -s), (0.0, s, c))


def rot_y(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))


def rot_z(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def matmul(a, b):
    return tuple(
        tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3)
    )


def transpose(m):
    return tuple(tuple(m[j][i] for j in range(3)) for i in range(3))


def apply(m, v):
    return tuple(sum(m[i][k] * v[k] for k in range(3)) for i in range(3))


def column(m, j):
    return (m[0][j], m[1][j], m[2][j])


def from_columns(x, y, z):
    return tuple((x[i], y[i], z[i]) for i in range(3))


@functools.lru_cache(maxsize=4096)
def ypr_matrix(yaw, pitch, roll):
    """FreeCAD's App.Rotation(yaw, pitch, roll) as a matrix (cached: measures such as
    program.extrusion_corners ask for every corner of every part, and a program has few planes)."""
    return matmul(rot_z(yaw), matmul(rot_y(pitch), rot_x(roll)))


def matrix_ypr(m):
    """Inverse of ypr_matrix; pitch in [-90, 90], yaw and roll in (-180, 180]."""
    sp = max(-1.0, min(1.0, -m[2][0]))
    pitch = math.degrees(math.asin(sp))
    if abs(sp) < 1.0 - 1e-12:
        yaw = math.degrees(math.atan2(m[1][0], m[0][0]))
        roll = math.degrees(math.atan2(m[2][1], m[2][2]))
    else:  # gimbal lock: fold roll into yaw
        yaw = math.degrees(math.atan2(-m[0][1], m[1][1]))
        roll = 0.0
    return (_clean_angle(yaw), _clean_angle(pitch), _clean_angle(roll))


def _clean_angle(a):
    """Round away floating-point dust so round trips give 90.0, not 89.99999999999999."""
    r = round(a, 9)
    if r == 0.0:
        return 0.0  # also turns -0.0 into 0.0
    return 180.0 if r == -180.0 else r


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def dot(a, b):
    return sum(x * y for x, y in zip(a, b))


def norm(a):
    return math.sqrt(dot(a, a))


def normalized(a):
    n = norm(a)
    return tuple(x / n for x in a)
