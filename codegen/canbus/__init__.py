"""Vehicle-network integration over SocketCAN: DBC, frame C, nodes, vcan provisioning.

Modules (one job each):

- :mod:`.e2e`: CRC-8 SAE J1850 as AUTOSAR E2E profile 1 uses it (data ID, 4-bit alive counter),
  the Python reference of the C check.
- :mod:`.dbc`: the network description (DBC, generated from the design's limits and rates) and the
  bus-load report.
- :mod:`.frames`: renders the frame C (pack/unpack, saturating encode, E2E check); Python mirror
  of the encoder.
- :mod:`.nodes`: sources and executables of the suspension ECU and the motor drive.
- :mod:`.vcan`: where a vcan bus can be had: the host, or inside user-mode-linux.
- :mod:`.uml`: runs a scenario script inside one user-mode-linux boot.
- :mod:`.plant_node`: the Python plant node (car + motor, python-can ``socketcan``).
- :mod:`.scenario`: closed-loop runs over the bus (lock-step or real time), with faults.
- :mod:`.reference`: the in-process SIL of the same C, with and without the bus quantisation.
- :mod:`.report`: decoded CSV of a candump log, plot, summary.

(The package is not called ``can``: that would shadow python-can.)
"""
