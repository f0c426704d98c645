"""The device engine: the parts of a time step, composed, and the host's handle on them.

Parts, each handed its inputs explicitly (no part reads another's attributes):

* :class:`~taichi_dem.state.Switches` (which terms exist), :class:`~taichi_dem.state.Params`
  (pair table, walls, constants) and :class:`~taichi_dem.state.DeviceState` (particles, list
  rows, contact history);
* :class:`~taichi_dem.contact_pass.ContactPass` (state, params) -> forces and torques;
* :class:`~taichi_dem.integrate.Integrator` (state, params) -> kick, drift, sleeping;
* :class:`~taichi_dem.renumber.PairLists` (state) -> list rebuilds, history carried over, slots
  renumbered in cell order;
* :class:`~taichi_dem.step.StepBody`: the one definition of a step, from those three;
* :mod:`~taichi_dem.drivers`: one thread, the CPU team, one launch per loop; each only decides
  how many steps per launch and how the threads split the work; :class:`~taichi_dem.paths.PathChooser`
  picks between one thread and the parallel driver on a CPU;
* :mod:`~taichi_dem.status`: the one set of status bits the launches return.

:class:`Engine` holds them for :class:`~taichi_dem.simulation.Simulation`. Host code reads the
device fields as ``engine.st.<name>``; ``engine.<name>`` reads the same field (the device
state's names are the engine's, for scripts written against one object).
"""

import taichi as ti

from .contact_pass import ContactPass
from .coulomb_near import NearCoulomb
from .drivers import MAX_FUSED, OneThread, PerLoop, Team, TeamTimeout  # noqa: F401
from .integrate import Integrator
from .neighbor import on_cpu
from .paths import SERIAL_BELOW, SERIAL_BELOW_TEAM, PathChooser, team_threads
from .renumber import PairLists
from .state import DeviceState, ListGeometry, Params, Switches  # noqa: F401
from .status import TEAM_FAILED
from .step import StepBody


class Engine:
    """The parts of one engine (see the module docstring) and the host calls that run them.

    ``cpu_serial``: True/False fixes the CPU driver (one thread / the parallel one), None lets
    :class:`PathChooser` time both. ``cpu_team``: on a CPU with several Taichi threads, the
    parallel driver is the team (:class:`~taichi_dem.drivers.Team`); False: one launch per loop,
    as on a GPU."""

    def __init__(self, st: DeviceState, pr: Params, sw: Switches, cpu_serial=None, cpu_team=True):
        self.st, self.pr, self.sw = st, pr, sw
        self.contact = ContactPass(st, pr, sw)
        self.integrator = Integrator(st, pr, sw)
        self.lists = PairLists(st, pr, sw)
        self.body = StepBody(st, pr, sw, self.contact, self.integrator)
        self.near = NearCoulomb(st, sw) if sw.far_field else None  # long-range charges: the near part
        self.one_thread = OneThread(self.body)
        self.per_loop = PerLoop(self.body)
        self.team_size = team_threads() if on_cpu() else 1
        self.team_driver, self.driving = None, None
        self.drive(cpu_serial, cpu_team)

    def drive(self, cpu_serial=None, cpu_team=True):
        """Choose the CPU drivers (see the class docstring). Every driver runs on the same fields and a
        driver's kernels compile at its first launch, so one engine serves Simulations of any of these
        settings; a new setting starts a new :class:`PathChooser`, the same one keeps the one it has."""
        if self.driving == (cpu_serial, cpu_team):
            return
        self.driving = (cpu_serial, cpu_team)
        self.team = bool(cpu_team) and self.team_size >= 2  # the parallel driver is the CPU team
        if self.team and self.team_driver is None:
            self.team_driver = Team(self.body, self.team_size)
        if not on_cpu():
            cpu_serial = False
        elif (ti.lang.impl.current_cfg().cpu_max_num_threads == 1
              or self.st.capacity < (SERIAL_BELOW_TEAM if self.team else SERIAL_BELOW)):
            cpu_serial = True if cpu_serial is None else cpu_serial
        self.path = PathChooser(cpu_serial, self.st.capacity)

    # -- the device state's fields and the sizes, by the names host code uses
    def __getattr__(self, name):
        st = self.__dict__.get("st")
        if st is None or name.startswith("__"):
            raise AttributeError(name)
        try:
            return getattr(st, name)
        except AttributeError:
            raise AttributeError(f"Engine has no {name!r} (not in its device state either)") from None

    @property
    def skin(self) -> float:
        return self.pr.skin

    @property
    def coulomb_cutoff(self) -> float:
        return self.pr.coulomb_cutoff

    @property
    def half(self) -> bool:
        return self.sw.half

    @property
    def colored(self) -> bool:
        """The slab list (its first name)."""
        return self.sw.slabs

    @property
    def sleep(self) -> bool:
        return self.sw.sleep

    @property
    def coulomb(self) -> bool:
        return self.sw.coulomb

    @property
    def reorder_on(self) -> bool:
        return self.sw.reorder

    def set_wall(self, k, pk, mat_id):
        self.pr.set_wall(k, pk, mat_id)

    # -- drivers
    def serial(self) -> bool:
        """Run this stretch on one thread? The drivers give the same bits, so this is a speed
        decision only (see :class:`PathChooser`)."""
        return self.path.serial

    def fused(self) -> bool:
        """Run whole steps per launch: on one thread, or as a CPU team."""
        return self.serial() or self.team

    def run_fused(self, n, steps, dt, t0, hist_dt0, first) -> int:
        """Up to ``steps`` whole steps in one launch on the driver :meth:`serial` says
        (:meth:`StepBody.steps`); ``first`` = 1 evaluates the forces at t0 first (history
        advanced by hist_dt0). Returns ``done << STEP_SHIFT | bits`` (:func:`status.unpack`)."""
        if self.serial():
            return self.one_thread.run(n, steps, dt, t0, hist_dt0, first)
        r = self.team_driver.run(n, steps, dt, t0, hist_dt0, first, 0)
        if r == TEAM_FAILED:
            raise TeamTimeout(f"a CPU team worker did not reach a barrier ({self.team_size} Taichi "
                              "threads expected); run with Simulation(cpu_team=False)")
        return r

    def integrate(self, n: int, kick: float, dt: float, t: float) -> int:
        """One kick (by ``kick``) and drift of every particle, one launch; returns the status bits."""
        return self.per_loop.integrate(n, kick, dt, t)

    def compute_forces(self, n: int, t: float, dt: float, hist_dt: float):
        """Forces at time t in one launch per loop (:meth:`PerLoop.forces`)."""
        self.per_loop.forces(n, t, dt, hist_dt)

    def forces(self, n: int, t: float, dt: float, hist_dt: float):
        """Evaluate forces and torques at time t (history advanced by hist_dt), on the driver
        the path says."""
        if self.fused():
            self.run_fused(n, 0, dt, t, hist_dt, 1)
        else:
            self.per_loop.forces(n, t, dt, hist_dt)

    def zero_forces(self, n: int):
        self.per_loop.zero_forces(n)

    def n_asleep(self, n: int) -> int:
        return self.integrator.n_asleep(n)

    # -- pair lists
    def rebuild(self, n: int) -> int:
        return self.lists.rebuild(n)

    def remap_history(self, n: int):
        self.lists.remap_history(n)

    def sort_slabs(self, n: int):
        self.lists.sort_slabs(n)

    def set_order(self, n: int, order):
        self.lists.set_order(n, order)

    def backward_pairs(self, n: int) -> int:
        return self.lists.backward_pairs(n)
