"""tagvio.sim: a visual-inertial simulator with AprilTags and textured surfaces.

``load_scenario(name_or_path)`` reads a scenario (built-in names in :data:`SCENARIOS`, YAML files in
``sim/scenarios/``); ``generate(scenario, seed)`` makes a :class:`Recording` in memory (IMU, exact
ground truth, true tag detections; images rendered on demand); ``simulate(scenario, out, fmt)``
writes a dataset that the io readers load like a real recording.
"""

from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import SCENARIOS, load_scenario, scenario_from_dict
from tagvio.sim.source import RecordingSource, recording_source
from tagvio.sim.spec import Scenario
from tagvio.sim.writer import simulate, write_recording

__all__ = [
    "SCENARIOS",
    "Recording",
    "RecordingSource",
    "Scenario",
    "generate",
    "load_scenario",
    "recording_source",
    "scenario_from_dict",
    "simulate",
    "write_recording",
]
