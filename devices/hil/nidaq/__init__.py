"""Hardware in the loop for NI-DAQmx: the twin served as an NI device over NI's gRPC
device API (``nidaqmx_grpc.NiDAQmx``, the stubs inside the nidaqmx package).

The bench's NI driver (:mod:`devices.nidaq.driver`) — or any program using nidaqmx with
``grpc_options`` — talks to this server as it would to NI's gRPC device server on a lab
PC. Behind the rig file's physical channels sits a real-time
:class:`~devices.twin.TwinDevice` (the same twin and sensor model as the embedded
device): digital lines switch the manifold and the supply, analogue outputs hold the
command, the supply setpoint and the load valve, and hardware-timed tasks play the
command on the twin's clock while the analogue inputs fill with what the rig's
transducers emit (volts, or amperes for current channels, as DAQmx reports them).

- :class:`TwinRig`: the rig behind the device; one thread runs the twin (idle, settling
  after a manifold change, acquisitions), every RPC only reads or queues.
- :class:`NidaqServicer`: the RPCs nidaqmx's public API makes for tasks, channels,
  timing, triggers, reads, writes, start/stop/clear, the attributes it asks for and the
  device's physical channels and ranges; every other RPC answers the DAQmx error of a
  device without the feature, naming the RPC. A bad request is a gRPC error carrying
  a DAQmx error code (``ni-error`` trailing metadata), which nidaqmx raises as
  ``DaqError``.
- :class:`NidaqHilServer`: the grpc server (loopback unless ``allow_remote``; bounded
  tasks, channels, buffers and message sizes); ``start()`` returns the port.

Modules: :mod:`.status` (codes, bounds), :mod:`.device` (the device's channels),
:mod:`.tasks`, :mod:`.engine` (the timing engine of streaming tasks), :mod:`.rig`
(:class:`~.rig.TwinRig`), :mod:`.servicer` (:class:`~.servicer.NidaqServicer`),
:mod:`.server` (:class:`~.server.NidaqHilServer`).
"""
