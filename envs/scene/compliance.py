"""A living orchard's physics (DragonFruitPick-v1's `branches="compliant"` and `wind` options): each
cladode hangs from its attachment on two hinges with a spring and a damper, carries the mass of a
real cladode, and a seeded gust process moves the springs' rest angles. docs/living.md has the
numbers and where each comes from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Succulent tissue is about 90 % water: density of water. Hylocereus stems are ~90-93 % water
#: (GUESSED from the general cactus figure; no cladode density was found).
CLADODE_DENSITY = 1000.0  # kg/m^3
#: The modelled wings are full boxes; a real wing tapers to its rim and the core is a thin triangle,
#: so about half the box volume is tissue (GUESSED, from the cross-section drawings of Sec. 2.1's Fig. 1).
CLADODE_FILL = 0.5
#: Dragon fruit weigh 150-600 g (Hylocereus undatus); the fruit's ellipsoid at FRUIT_DENSITY weighs
#: 0.17-0.51 kg for the sampled sizes (the ellipsoid is fuller than the fruit: below water's density).
FRUIT_DENSITY = 750.0  # kg/m^3
#: The cladode's first sway mode about its attachment [Hz] and its damping ratio. Hanging plant
#: shoots and small branches sway at about 1-3 Hz with damping ratios of 0.05-0.2 (tree-branch
#: vibration studies for fruit shakers); a fleshy cladode on a cable is at the soft end (GUESSED).
SWAY_HZ = 1.2
SWAY_DAMPING_RATIO = 0.15
#: Rotor inertia on the hinges [kg m^2]: keeps the stiff, light ends of the pool stable at 4 ms steps.
SWAY_ARMATURE = 1e-3
#: Largest sway angle [rad]: a hinge limit, so that a hard push cannot fold a cladode over.
SWAY_LIMIT = 1.2


def cladode_mass(length: float, wing_width: float, thickness: float) -> float:
    """Mass [kg] of a three-winged cladode of this length, wing width and wing thickness [m]."""
    return CLADODE_DENSITY * CLADODE_FILL * 3 * wing_width * thickness * length


def cladode_inertia(mass: float, length: float, wing_width: float) -> np.ndarray:
    """Principal inertia [kg m^2] about the centre of mass (x, y across the cladode, z along it):
    a rod of the cladode's length plus the wings' spread about the axis."""
    across = mass * (length**2 / 12 + wing_width**2 / 6)
    return np.array([across, across, mass * wing_width**2 / 3])


def sway_spring(mass: float, length: float) -> tuple[float, float]:
    """(stiffness [N m/rad], damping [N m s/rad]) of a hinge at one end of a cladode of this mass and
    length that sways at SWAY_HZ with SWAY_DAMPING_RATIO (gravity is compensated: the sampled pose is
    the rest pose)."""
    inertia = mass * length**2 / 3  # a rod about its end
    w = 2 * np.pi * SWAY_HZ
    k = inertia * w**2
    return float(k), float(2 * SWAY_DAMPING_RATIO * np.sqrt(k * inertia))


def fruit_mass(radius: float, length: float) -> float:
    """Mass [kg] of the fruit's ellipsoid (radius, length along its axis)."""
    return float(FRUIT_DENSITY * 4 / 3 * np.pi * radius**2 * length / 2)


# -- wind --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class WindPreset:
    """A gust process on each cladode's two sway angles: an Ornstein-Uhlenbeck process of the springs'
    rest angles with a standard deviation of `tip_std` [m] at a 0.5 m lever (the angle is tip_std / 0.5
    m, the same for every cladode) and correlation time `gust_time` [s], plus a gust common to the row
    of `common` times that amplitude (the wind blows across the row: along world x)."""

    tip_std: float
    gust_time: float
    common: float


WIND_LEVER = 0.5  # m: the lever at which a preset's tip_std is given
#: The presets (docs/living.md measures the tip amplitudes they give, spring dynamics included).
WIND_PRESETS = {
    "calm": WindPreset(0.0, 1.0, 0.0),
    "breeze": WindPreset(0.0025, 1.5, 0.5),
    "windy": WindPreset(0.007, 1.0, 0.7),
}


class Gusts:
    """The seeded gust process of one episode: each step() advances it by dt and returns the rest
    angles (n_branches, 2) [rad] about each cladode's local x and y hinge axes."""

    def __init__(self, preset: WindPreset, frames: np.ndarray, rng: np.random.Generator):
        """frames: (n_branches, 3, 3) rest orientations of the cladodes (world from body)."""
        self.preset, self.rng = preset, rng
        self.frames = np.asarray(frames, float)
        n = len(self.frames)
        self._own = np.zeros((n, 2))
        self._common = np.zeros(2)  # world x (across the row) and y (along it)
        self.angles = np.zeros((n, 2))

    def step(self, dt: float) -> np.ndarray:
        """Advance by dt [s]; the new rest angles."""
        p = self.preset
        if p.tip_std == 0.0:
            return self.angles
        a = np.exp(-dt / p.gust_time)
        s = np.sqrt(1 - a * a)
        sigma = p.tip_std / WIND_LEVER
        n = len(self.frames)
        self._own = a * self._own + s * sigma * self.rng.normal(size=(n, 2))
        self._common = a * self._common + s * sigma * p.common * self.rng.normal(size=2) * np.array([1.0, 0.3])
        # the common gust pushes along world x (across the row) and y: rotations about world -y and x
        w = np.array([self._common[1], -self._common[0], 0.0])
        # ... seen in each cladode's frame: its x and y hinge axes
        local = np.einsum("bji,j->bi", self.frames, w)[:, :2]
        self.angles = np.clip(self._own * np.sqrt(max(0.0, 1 - p.common**2)) + local, -SWAY_LIMIT, SWAY_LIMIT)
        return self.angles
