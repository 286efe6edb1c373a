"""flexrig: the command-line application that composes firmware_model, hal and sim_plant."""
__version__ = "0.1.0"
