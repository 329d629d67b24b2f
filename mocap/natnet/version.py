"""NatNet stream versions: which layout a packet has depends on the version."""

from __future__ import annotations

from typing import NamedTuple

from youbot_hil.common.errors import NatNetDecodeError


class Version(NamedTuple):
    """A four-part version (major, minor, build, revision); compares like a tuple."""

    major: int
    minor: int = 0
    build: int = 0
    revision: int = 0

    def at_least(self, major: int, minor: int = 0) -> bool:
        """True if this version is ``major.minor`` or later."""
        return (self.major, self.minor) >= (major, minor)

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.build}.{self.revision}"


#: The stream versions whose frame layout this codec reads and writes (NatNet 3.x and 4.x).
SUPPORTED_MAJORS = (3, 4)
#: The version the simulated server streams by default (Motive 3.x streams NatNet 4.1).
DEFAULT_VERSION = Version(4, 1, 0, 0)


def check_version(version: Version) -> Version:
    """Return ``version`` if its layout is supported, else raise NatNetDecodeError."""
    if version.major not in SUPPORTED_MAJORS:
        raise NatNetDecodeError(
            f"NatNet stream version {version} is not supported (need 3.x or 4.x)"
        )
    return version


def sized_sections(version: Version) -> bool:
    """NatNet 4.1 and later put a byte count after each section count."""
    return version.at_least(4, 1)
