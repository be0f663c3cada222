"""Fixtures shared by the emulator and adapter tests: an in-process STM32 emulator on a real pty."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator

import pytest

from policies.deploy.emulator import Emulator, EmulatorConfig

from rawhost import RawHost

#: Emulator seconds per wall second in these tests.
SCALE = 2.0


@pytest.fixture(autouse=True)
def fast_thread_switch() -> Iterator[None]:
    """The emulator shares the GIL with the host threads in these tests: switch often."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    yield
    sys.setswitchinterval(old)


@pytest.fixture
def emulator() -> Iterator[Callable[..., Emulator]]:
    """Factory of started emulators (clear scene 1 by default), stopped after the test."""
    started: list[Emulator] = []

    def make(**kw: object) -> Emulator:
        kw.setdefault("scene_seed", 1)
        kw.setdefault("mix", "clear")
        kw.setdefault("time_scale", SCALE)
        em = Emulator(EmulatorConfig(**kw)).start()  # type: ignore[arg-type]
        started.append(em)
        return em

    yield make
    for em in started:
        em.stop()


@pytest.fixture
def host_factory() -> Iterator[Callable[[str], RawHost]]:
    hosts: list[RawHost] = []

    def make(port: str) -> RawHost:
        h = RawHost(port)
        hosts.append(h)
        return h

    yield make
    for h in hosts:
        h.close()
