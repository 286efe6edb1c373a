"""The virtual rig: the devices on the bus that stand in for a real rig's (the hub's motor driver
or a simulated vendor drive, the strain amplifier, the tip accelerometer, fault injection), around
the plant of sim_plant, as one node that firmware_model.Loop drives as it drives the firmware.

Its own package, beside sim_plant and hal rather than inside either: the devices speak CAN
frames (hal's codec and ports) and step the physics (sim_plant), and the physics must not know
a bus.  One device per module, each configured by a dataclass that validates itself."""
from .accelerometer import AccelConfig, TipAccelerometer
from .drivers import DriverConfig, make_driver
from .hub_driver import HubDriver
from .injection import KINDS, Injection, InjectionError, Injector, parse_injection
from .node import RigNode
from .odrive import SimODrive, SimODriveConfig
from .strain_amp import GaugeConfig, StrainAmp

__all__ = ["AccelConfig", "DriverConfig", "GaugeConfig", "HubDriver", "Injection", "InjectionError", "Injector", "KINDS",
           "RigNode", "SimODrive", "SimODriveConfig", "StrainAmp", "TipAccelerometer", "make_driver", "parse_injection"]
