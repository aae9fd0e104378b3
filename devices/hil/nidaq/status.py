"""DAQmx status codes the served device answers with, and the server's bounds."""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)

#: bounds: tasks alive at once, channels a task, samples × channels a task's buffer,
#: values one read returns, a request's size, a read's longest wait [s]
MAX_TASKS = 32
#: event streams open at once (each holds a grpc worker thread while it runs)
MAX_EVENT_STREAMS = 4
MAX_CHANNELS = 32
#: a channel list's characters (32 names take a few hundred)
MAX_LIST_CHARS = 4096
MAX_BUFFER_VALUES = 2**23
MAX_READ_VALUES = 2**21
MAX_MESSAGE_BYTES = 32 * 1024 * 1024
MAX_WAIT_S = 60.0
MAX_ON_DEMAND_SAMPLES = 1000
#: the PCIe-6363's AO FIFO [samples, shared by the channels]: a generation takes samples
#: from the task's buffer into it ahead of the clock, so the buffer frees up that early
AO_FIFO_SAMPLES = 8191
#: how often the server looks for tasks whose client's connection has gone [s]
REAP_S = 0.5
#: grpc worker threads (reads wait in one each)
WORKERS = 8
#: the twin's real-time chunks while served: one wake of the sample loop (1 ms), so a
#: sample becomes readable at most a wake after it is due (devices/lateness.py)
SERVE_CHUNK_S = 0.001
#: the rig thread's idle period: how soon a manifold change or a start is taken up [s]
IDLE_S = 0.005
#: what nidaqmx is told of the driver (≥ 24.5: it asks for the default read count)
DRIVER_VERSION = (24, 8, 0)

# DAQmx error codes (nidaqmx.error_codes.DAQmxErrors)
E_SAMPLES_NOT_YET_AVAILABLE = -200284
E_SAMPLES_WILL_NEVER_BE_AVAILABLE = -200278
E_PHYSICAL_CHAN_DOES_NOT_EXIST = -200170
E_INVALID_DEVICE_ID = -200220
E_INVALID_ATTRIBUTE_VALUE = -200077
E_ATTRIBUTE_NOT_SUPPORTED = -200452
E_INVALID_TASK = -200088
E_DUPLICATE_TASK = -200089
E_RESOURCE_RESERVED = -50103
E_READ_BUFFER_TOO_SMALL = -200229
E_SAMP_RATE_TOO_HIGH = -200332
E_SAMPS_PER_CHAN_TOO_BIG = -200306
E_OUTPUT_BUFFER_EMPTY = -200462
E_NO_MORE_SPACE = -200293
E_WRITE_NUM_CHANS_MISMATCH = -200524
E_PHYS_CHAN_MEAS_TYPE = -200431
E_INVALID_TERM = -200254
E_TOO_MANY = -200592
E_TASK_RUNNING = -200479  # CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING
E_NO_CHANS = -200478  # CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK
E_CHAN_ALREADY_IN_TASK = -200489
E_SAMPLES_NO_LONGER_AVAILABLE = -200279  # a continuous task's buffer overran
E_TOO_MANY_CHANS = -200168
E_DEV_CANNOT_BE_ACCESSED = -201003
E_GEN_STOPPED_TO_PREVENT_REGEN = -200290  # a non-regenerating AO not fed in time
E_SAMPLES_CAN_NOT_YET_BE_WRITTEN = -200292  # no space in the output buffer by the timeout
E_WRITE_FAILS_BUFFER_SIZE_AUTO = -200547  # a write larger than the auto-sized buffer
E_NUM_LINES_MISMATCH = -200463
E_WAIT_NEXT_CLK_MISSED = -209802  # HWTSP: a sample clock passed before the wait
E_WAIT_NEXT_CLK_MISSED_3 = -209803  # … three or more of them
E_FUNCTION_NOT_SUPPORTED = -209876  # FunctionNotSupportedForDevice
E_EVERY_N_NOT_SUPPORTED = -200981  # EveryNSamplesAcqIntoBufferEventNotSupportedByDevice
E_SIGNAL_EVENTS_NOT_SUPPORTED = -200982
E_EVERY_N_NON_BUFFERED = -200848  # EveryNSamplesEventNotSupportedForNonBufferedTasks
E_EVENT_REGISTERED = -200960  # an event of that type is registered on the task already
#: EveryNSamplesEventType
ACQUIRED_INTO_BUFFER, TRANSFERRED_FROM_BUFFER = 1, 2
E_DIG_LINES_RESERVED = -200587
E_WAIT_UNTIL_DONE = -200560
E_WAIT_NEXT_CLK_NOT_SUPPORTED = -200863
E_TASK_NOT_RUNNING = -200983  # the wait needs a started task

# DAQmx constants (nidaqmx.constants)
TERMINAL_CODES = {10106: "differential", 10083: "rse", 10078: "nrse", 12529: "pseudo_differential"}
TERM_BITS = {"rse": 1, "nrse": 2, "differential": 4, "pseudo_differential": 8}
FINITE, CONTINUOUS, HWTSP = 10178, 10123, 12522
ALLOW_REGEN, DONT_ALLOW_REGEN = 10097, 10158  # RegenerationMode
SAMPLE_CLOCK, ON_DEMAND = 10388, 10390  # SampleTimingType
TRIG_DIGITAL_EDGE, TRIG_NONE = 10150, 10230  # TriggerType
GROUP_BY_SCAN = 1
PRODUCT_CATEGORY_X_SERIES, BUS_PCIE = 15858, 13612  # ProductCategory, BusType
TASK_ABORT_MODES = (1, 6)  # TaskMode.TASK_STOP, TASK_ABORT
COUNT_UP, COUNT_DOWN = 10128, 10124
COUNT_EDGES = 10125  # UsageTypeCI
USAGE_VOLTAGE, USAGE_CURRENT = 10322, 10134
#: ChannelType of each kind of channel
CHAN_TYPES = {"ai": 10100, "ao": 10102, "di": 10151, "do": 10153, "ci": 10131}


class DaqmxStatus(Exception):
    """A DAQmx error to answer with: ``code`` (negative) and a message."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
