"""Vehicle-network integration over CAN (python-can): DBC, frame C, nodes, buses.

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
- :mod:`.plant_node`: the Python plant node (car + motor; python-can's public API, any interface).
- :mod:`.cnodes`: the generated ECU and drive logic C on any python-can bus (ctypes).
- :mod:`.virtual`: the whole demo in one process on python-can's ``virtual`` interface.
- :mod:`.scenario`: closed-loop runs over the bus (lock-step or real time), with faults.
- :mod:`.reaper`: watchdog that kills the user-mode-linux guest and removes temporary folders
  when the parent dies; SIGTERM/SIGHUP as Ctrl-C.
- :mod:`.reference`: the in-process SIL of the same C, with and without the bus quantisation.
- :mod:`.report`: bus logs (python-can readers and writers: candump, ASC, BLF), decoded CSV,
  plot, summary.

(The package is not called ``can``: that would shadow python-can.)
"""
