"""FMI 2.0 (default) or FMI 3.0 Co-Simulation FMU of the two-layer controller, built from the generated C.

:func:`build_fmu` takes an :class:`~codegen.emit.Emission` (any precision, host target) and
returns an :class:`Fmu`: the ``.fmu`` archive (bytes) with

``modelDescription.xml``          inputs stroke (m), body_velocity (m/s), i_meas (A); outputs
                                  voltage (V), i_ref (A), status and faults (integer bits);
                                  DefaultExperiment stepSize = the current-loop period;
``binaries/linux64/<id>.so``      the emission's C and the FMI wrapper built with gcc and the
                                  strict flags of :mod:`codegen.cflags` (those of the SIL library);
``sources/``                      the same C (+ ``buildDescription.xml``), to build other platforms;
``documentation/``                the emission's README and manifest, the FMI header licence.

The wrapper (``templates/fmu/fmi2_cs.c.j2``) is written against the standard FMI 2.0 headers
(``codegen/fmu/fmi2/``, BSD-2, licence kept beside them). ``build_fmu(em, fmi_version="3.0")``
builds the FMI 3.0 FMU instead (``templates/fmu/fmi3_cs.c.j2`` against ``codegen/fmu/fmi3/``;
Float64/Int32 variables plus the independent ``time``, ``binaries/x86_64-linux/``, the instance
allocated with calloc because FMI 3.0 has no memory callbacks). Both wrappers share the sample
function ``templates/fmu/_sample.c.j2``, so both give the SIL's outputs bit for bit. The same inputs give the same FMU bytes:
the GUID is derived from the content, zip entries are sorted with fixed timestamps.
"""

from .package import FMI_VERSION, FMI_VERSIONS, Fmu, FmuError, build_fmu, model_identifier

__all__ = ["FMI_VERSION", "FMI_VERSIONS", "Fmu", "FmuError", "build_fmu", "model_identifier"]
