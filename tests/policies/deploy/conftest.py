"""Fixtures shared by the emulator and adapter tests: an in-process STM32 emulator on a real pty."""

from __future__ import annotations

import gc
import sys
from collections.abc import Callable, Iterator

import pytest

from policies.deploy.emulator import Emulator, EmulatorConfig
from policies.deploy.host.run import frozen_heap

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


@pytest.fixture(autouse=True)
def no_full_collections() -> Iterator[None]:
    """The heap the suite's earlier tests left (620k objects by here) frozen for the test. Host and
    emulator share this process: a full collection over that heap (280-520 ms in the full suite)
    stopped both, so the host's heartbeat went quiet past the watchdog's 3 periods (150 ms) and the
    arm stopped mid-motion; run alone, the heap was small and the pauses short."""
    with frozen_heap():
        yield


@pytest.fixture
def emulator() -> Iterator[Callable[..., Emulator]]:
    """Factory of started emulators (clear scene 1 by default), stopped after the test."""
    started: list[Emulator] = []

    def make(**kw: object) -> Emulator:
        kw.setdefault("scene_seed", 1)
        kw.setdefault("mix", "clear")
        kw.setdefault("time_scale", SCALE)
        em = Emulator(EmulatorConfig(**kw))  # type: ignore[arg-type]
        gc.freeze()  # its scene and model too (no_full_collections)
        em.start()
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
