"""Software stand-ins for the bench parts, in one named place (as PyMeasure keeps its fakes):

* :mod:`~cflab.hardware.emulators.uno` — :class:`EmulatedBoard`, the UNO firmware's protocol on a
  pty (the real sketch runs in simavr in the firmware tests);
* :mod:`~cflab.hardware.emulators.fake_nidaqmx` — :class:`FakeNidaqmx`, the ``nidaqmx`` API
  surface the DAQ driver uses;
* :mod:`~cflab.hardware.emulators.dynamixel_bus` — :class:`EmulatedDynamixel`, Dynamixel
  Protocol 2.0 on a pty;
* :mod:`~cflab.hardware.emulators.virtual_bench` — :class:`VirtualBench`: all of them plus a
  rig file, backed by the twin.

Only this package (besides :mod:`cflab.sim` and :func:`cflab.open_rig`) may use the twin. Its
modules import on use: ``from cflab.hardware.emulators.virtual_bench import virtual_bench``.
"""
