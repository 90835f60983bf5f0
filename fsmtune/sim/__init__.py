"""The sampled closed-loop simulator, its scenarios and the loop analysis.

Modules: :mod:`.discretise` (exact ZOH of the plant), :mod:`.loop` (one loop period on numpy or
CasADi ops, and the per-scenario data), :mod:`.oracle` (the per-sample NumPy loop),
:mod:`.graph` (the CasADi graph of the free gains), :mod:`.compile` (compiled functions and
their cache), :mod:`.scenarios` (with :mod:`.scenario_file`, reading scenario files),
:mod:`.simulate` (metrics of a parameter set), :mod:`.analysis` (stability, Ms, margins, ILC
norm) with :mod:`.linear_loop` (the linear closed loop as a state space), :mod:`.lti`
(excitable radius, frequency response, ``Ms``) and :mod:`.steady` (the closed-form steady state
of a linear loop), and :mod:`.plots`. The model and the timing convention:
docs/model.md#the-sampled-loop.
CasADi and matplotlib are imported only when a function needs them.
"""
from .analysis import (LoopAnalysis, analyse_loop, closed_loop_ss, excitable_radius, ilc_norm,
                       sensitivity_peak)
from .discretise import PlantDiscretisation, discretise_plant, plant_ss
from .graph import ClosedLoop, GraphPool, build_closed_loop, loop_data
from .oracle import RawRun, run_numpy
from .scenarios import Scenario, Sine, get_scenarios, load_scenarios, paper_sim, paper_table1
from .simulate import SIM_SCHEMA, ScenarioResult, SimResult, simulate
from .loop import DIVERGENCE_FACTOR, OUTPUTS, ScenarioData, scenario_data, step

__all__ = ["LoopAnalysis", "analyse_loop", "closed_loop_ss", "excitable_radius", "ilc_norm",
           "sensitivity_peak", "PlantDiscretisation", "discretise_plant", "plant_ss", "ClosedLoop",
           "GraphPool", "build_closed_loop", "loop_data", "RawRun", "run_numpy", "Scenario", "Sine", "get_scenarios",
           "load_scenarios", "paper_sim", "paper_table1", "SIM_SCHEMA", "ScenarioResult",
           "SimResult", "simulate", "DIVERGENCE_FACTOR", "OUTPUTS", "ScenarioData",
           "scenario_data", "step"]
