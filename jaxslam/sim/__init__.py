"""Simulation: named scenarios and the batched simulator."""

from jaxslam.sim.bench_scenarios import bench_scenario, cluttered_bench
from jaxslam.sim.builders import integrate, slots_needed
from jaxslam.sim.catalog import SCENARIOS, get_scenario
from jaxslam.sim.simulate import observation_slots, simulate
from jaxslam.types import Scenario, SimData

__all__ = ["SCENARIOS", "Scenario", "SimData", "bench_scenario", "cluttered_bench", "get_scenario", "integrate", "observation_slots", "simulate", "slots_needed"]
