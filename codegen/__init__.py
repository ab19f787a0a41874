"""regen-suspension-codegen: two-layer control of an energy-regenerative suspension, from LMI
synthesis to verified embedded C."""

__version__ = "0.1.0"
