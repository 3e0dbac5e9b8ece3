"""Integer codes shared by the kernels and the Python layer: contact kinds and statuses.

Defined here once (issue 13, "one home for each thing"): the kernels compare against
these as compile-time constants, and :mod:`dem.contacts` re-exports them for the Python
side. Kept in ``dem/_kernels`` so that a kernel never imports the Python layer.
"""

from __future__ import annotations

__all__ = [
    "KIND_NAMES",
    "SPHERE_PUNCH",
    "SPHERE_SPHERE",
    "SPHERE_WALL",
    "STATUS_NAMES",
    "STATUS_NO_CONTACT",
    "STATUS_SLIP",
    "STATUS_STICK",
]

#: Candidate kinds (the ``kind`` column of :class:`dem.contacts.CandidateTable`): the
#: antagonist is a particle j > i, a wall index, or 0 for the punch.
SPHERE_SPHERE = 0
SPHERE_WALL = 1
SPHERE_PUNCH = 2
KIND_NAMES = ("sphere-sphere", "sphere-wall", "sphere-punch")

#: Outcome of a contact's local law: open (r = 0), inside the Coulomb cone, on its surface.
STATUS_NO_CONTACT = 0
STATUS_STICK = 1
STATUS_SLIP = 2
STATUS_NAMES = ("no contact", "stick", "slip")
