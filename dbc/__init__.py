"""The CAN schema (DBC files), shipped with the package so installed copies find it."""
from pathlib import Path

DBC_DIR = Path(__file__).resolve().parent
