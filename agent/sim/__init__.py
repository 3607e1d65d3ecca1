"""The simulated plant: blocks, PID, valves, instruments, historian and OPC UA server.

Public surface::

    from agent.sim import Plant, SimServer, load_plant_file

    plant = Plant(load_plant_file("config/plants/fired_heater.yaml"))
    async with SimServer(plant, port=4840, lockstep=True, allow_insecure=True) as srv:
        ...
"""

from agent.sim.pid import Mode
from agent.sim.plant import Plant, TagInfo, WriteOutcome
from agent.sim.plantfile import PlantFile, TrueModel, load_plant_file, parse_plant
from agent.sim.server import NAMESPACE_URI, SimServer, free_loopback_port

__all__ = [
    "NAMESPACE_URI",
    "Mode",
    "Plant",
    "PlantFile",
    "SimServer",
    "TagInfo",
    "TrueModel",
    "WriteOutcome",
    "free_loopback_port",
    "load_plant_file",
    "parse_plant",
]
