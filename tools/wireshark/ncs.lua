-- Wireshark dissectors for ncs: the packet envelope (protocol version 3) and its message bodies,
-- the virtual DAQ protocol (version 2) and netem-relay's juggling hop header.
--
--   tshark -X lua_script:tools/wireshark/ncs.lua -r capture.pcap -V
--   wireshark -X lua_script:tools/wireshark/ncs.lua capture.pcap
--
-- or copy this file into Wireshark's personal Lua plugin folder (Help > About > Folders,
-- usually ~/.local/lib/wireshark/plugins/). Specifications: docs/protocol.md (ncs),
-- daq/src/wire.rs (virtual DAQ), shell/src/relay/hop_header.rs and docs/netem-relay.md (hop
-- header).
--
-- All three register a heuristic dissector on UDP (ncs: "NC" and version 3; DAQ: 0xDA, version
-- 2, flags 0 or 1; hop header: "NJ" and version 1), and each has a preference for a UDP port
-- range (ncsp.udp_ports, ncsdaq.udp_ports, ncshop.udp_ports) on which every datagram is
-- dissected, whatever its first bytes. The launchers pick their ports at run time, so the
-- heuristics are what normally finds the packets.
--
-- Bodies are decoded exactly as the Rust decoders do: postcard varints (LEB128, at most 3, 5 or
-- 10 bytes for u16, u32, u64, the last byte bounded), zig-zag signed varints, f64 little-endian,
-- in the same order of checks. A datagram the receivers would refuse gets an expert info of the
-- "Malformed" group and a generated field `ncsp.refused` (`ncsdaq.refused`, `ncshop.refused`)
-- whose text is the receiver's first reason, in the words of the Rust error
-- (`ncs_protocol::DecodeError` for ncs). The tag is shown but not verified (no key here).
--
-- Everything is local to this file except the three protocols. Every read is bounds-checked
-- against the datagram's length, and each decoder runs under pcall: a bug in this file shows as
-- an expert info ("dissector bug") on the packet, never as a Lua error.

local MAX_PACKET_LEN = 1472 -- ncs_protocol::wire::MAX_PACKET_LEN
local HEADER_LEN = 25       -- ncs_protocol::wire::HEADER_LEN
local TAG_LEN = 16
local VERSION = 3
-- ncs_protocol::messages::limits
local MAX_OUTPUTS = 16
local MAX_INPUTS_PER_STEP = 8
local MAX_STEPS = 64

local DAQ_MAGIC = 0xDA
local DAQ_VERSION = 2
local DAQ_HEADER_LEN = 5
local DAQ_MAX_CHANNELS = 64
-- ncs_daq::wire::MAX_PACKET_LEN: header, the longest reply, tag, margin.
local DAQ_MAX_PACKET_LEN = DAQ_HEADER_LEN + 1 + 5 + 10 + 1 + DAQ_MAX_CHANNELS * 8 + TAG_LEN + 16

local HOP_VERSION = 1

local KIND_NAMES = {
    [0x01] = "SensorSample",
    [0x02] = "ControlSequence",
    [0x03] = "ActuatorReport",
    [0x10] = "ClockRequest",
    [0x11] = "ClockReply",
    [0x20] = "RunControl",
    [0x21] = "Command",
    [0x22] = "CommandAck",
    [0x23] = "RunControlAck",
    [0x30] = "Telemetry",
    [0x31] = "ServoState",
    [0x32] = "ActuatorTelemetry",
}
-- ncs_protocol::node_id
local NODE_NAMES = { [0] = "clock server", [0xFFFD] = "supervisor node", [0xFFFE] = "supervisor", [0xFFFF] = "probe" }
local SOURCE_NAMES = { [0] = "FreshSlot", [1] = "Hold", [2] = "Fallback", [3] = "Safe" }
local COMMAND_NAMES = { [0] = "Start", [1] = "Stop", [2] = "Hold", [3] = "EmergencyStop", [4] = "Resume" }
local ACTION_NAMES = { [0] = "SetParameter", [1] = "SetControlMode", [2] = "SetLaw", [3] = "SetReference", [4] = "Rearm", [5] = "SetGains" }
local OUTCOME_NAMES = { [0] = "Applied", [1] = "Refused" }
local NODE_STATE_NAMES = { [0] = "Idle", [1] = "Running", [2] = "Holding", [3] = "EmergencyStopped", [4] = "WatchdogSafe", [5] = "Stopped" }
local DAQ_REQUEST_NAMES = { [0] = "Describe", [1] = "ReadOutputs", [2] = "WriteInputs" }
local DAQ_REPLY_NAMES = { [0] = "Description", [1] = "Outputs", [2] = "Written", [3] = "Refused" }
local DAQ_REFUSAL_NAMES = { [0] = "InputCount", [1] = "NonFiniteInput" }

---------------------------------------------------------------------------------- protocols

local ncs_proto = Proto("ncsp", "ncs protocol (the packets between ncs nodes)")
local daq_proto = Proto("ncsdaq", "ncs virtual DAQ protocol")
local hop_proto = Proto("ncshop", "ncs netem-relay juggling hop header")

local F = {
    -- envelope
    magic = ProtoField.string("ncsp.magic", "Magic"),
    version = ProtoField.uint8("ncsp.version", "Version", base.DEC),
    kind = ProtoField.uint8("ncsp.kind", "Kind", base.HEX, KIND_NAMES),
    flags = ProtoField.uint8("ncsp.flags", "Flags", base.HEX),
    flag_tag = ProtoField.bool("ncsp.flags.tag", "Tag present", 8, nil, 0x01),
    flag_reserved = ProtoField.uint8("ncsp.flags.reserved", "Reserved", base.HEX, nil, 0xFE),
    sender = ProtoField.uint16("ncsp.sender", "Sender", base.DEC),
    sender_name = ProtoField.string("ncsp.sender.name", "Sender name"),
    destination = ProtoField.uint16("ncsp.destination", "Destination", base.DEC),
    destination_name = ProtoField.string("ncsp.destination.name", "Destination name"),
    run_id = ProtoField.uint32("ncsp.run_id", "Run id", base.HEX),
    seq = ProtoField.uint32("ncsp.seq", "Sequence number", base.DEC),
    send_time = ProtoField.int64("ncsp.send_time", "Send time (reference, ns)", base.DEC),
    body_len = ProtoField.uint32("ncsp.body_len", "Body length", base.DEC),
    tag = ProtoField.bytes("ncsp.tag", "Tag (keyed BLAKE3, not verified)"),
    undecoded = ProtoField.bytes("ncsp.undecoded", "Undecoded bytes"),
    refused = ProtoField.string("ncsp.refused", "Receivers refuse it"),
    -- SensorSample
    k = ProtoField.uint64("ncsp.sensor.k", "Sample index k", base.DEC),
    sampled_offset = ProtoField.int64("ncsp.sensor.sampled_offset", "Sampled, offset from send time (ns)", base.DEC),
    sampled_at = ProtoField.int64("ncsp.sensor.sampled_at", "Sampled at (reference, ns)", base.DEC),
    outputs = ProtoField.uint64("ncsp.sensor.outputs", "Outputs", base.DEC),
    output = ProtoField.double("ncsp.sensor.output", "Output"),
    relayed_present = ProtoField.bool("ncsp.sensor.relayed_present", "Actuator report relayed"),
    relayed_step = ProtoField.uint64("ncsp.sensor.relayed.step", "Relayed report: step", base.DEC),
    relayed_count = ProtoField.uint64("ncsp.sensor.relayed.applied_count", "Relayed report: applied inputs", base.DEC),
    relayed_applied = ProtoField.double("ncsp.sensor.relayed.applied", "Applied"),
    relayed_tau_present = ProtoField.bool("ncsp.sensor.relayed.tau_ca_present", "Relayed report: tau_ca present"),
    relayed_tau = ProtoField.int64("ncsp.sensor.relayed.tau_ca", "Relayed report: latest tau_ca (ns)", base.DEC),
    -- ControlSequence
    computed_at = ProtoField.uint64("ncsp.plan.computed_at", "Computed at step", base.DEC),
    lead = ProtoField.uint16("ncsp.plan.lead", "Lead (first step - computed at)", base.DEC),
    first_step = ProtoField.uint64("ncsp.plan.first_step", "First step", base.DEC),
    inputs_per_step = ProtoField.uint8("ncsp.plan.inputs_per_step", "Inputs per step (m)", base.DEC),
    values = ProtoField.uint64("ncsp.plan.values", "Values", base.DEC),
    steps = ProtoField.uint32("ncsp.plan.steps", "Steps", base.DEC),
    plan_step = ProtoField.uint64("ncsp.plan.step", "Step", base.DEC),
    input = ProtoField.double("ncsp.plan.input", "Input"),
    -- ActuatorReport
    report_step = ProtoField.uint64("ncsp.report.step", "Step", base.DEC),
    applied_count = ProtoField.uint64("ncsp.report.applied_count", "Applied inputs", base.DEC),
    applied = ProtoField.double("ncsp.report.applied", "Applied"),
    source = ProtoField.uint32("ncsp.report.source", "Source", base.DEC, SOURCE_NAMES),
    newest_plan_present = ProtoField.bool("ncsp.report.newest_plan_present", "Newest plan present"),
    newest_plan = ProtoField.uint64("ncsp.report.newest_plan", "Newest plan (computed at)", base.DEC),
    tau_ca_present = ProtoField.bool("ncsp.report.tau_ca_present", "tau_ca present"),
    tau_ca = ProtoField.int64("ncsp.report.tau_ca", "tau_ca of the newest plan (ns)", base.DEC),
    buffer_depth = ProtoField.uint32("ncsp.report.buffer_depth", "Buffer depth", base.DEC),
    plans_received = ProtoField.uint64("ncsp.report.plans_received", "Plans received", base.DEC),
    plans_discarded = ProtoField.uint64("ncsp.report.plans_discarded", "Plans discarded", base.DEC),
    slots_missed = ProtoField.uint64("ncsp.report.slots_missed", "Slots missed", base.DEC),
    -- ClockRequest / ClockReply
    t1 = ProtoField.int64("ncsp.clock.t1", "t1, client transmit (client's local clock, ns)", base.DEC),
    t2_offset = ProtoField.int64("ncsp.clock.t2_offset", "t2, offset from send time (ns)", base.DEC),
    t2 = ProtoField.int64("ncsp.clock.t2", "t2, server receive (reference, ns)", base.DEC),
    t3_offset = ProtoField.int64("ncsp.clock.t3_offset", "t3, offset from send time (ns)", base.DEC),
    t3 = ProtoField.int64("ncsp.clock.t3", "t3, server transmit (reference, ns)", base.DEC),
    -- RunControl
    command = ProtoField.uint32("ncsp.run.command", "Command", base.DEC, COMMAND_NAMES),
    epoch = ProtoField.int64("ncsp.run.epoch", "Epoch, step 0 (reference, ns)", base.DEC),
    period = ProtoField.int64("ncsp.run.period", "Period (ns)", base.DEC),
    -- Command / CommandAck
    cmd_id = ProtoField.uint32("ncsp.command.id", "Command id", base.DEC),
    cmd_action = ProtoField.uint32("ncsp.command.action", "Action", base.DEC, ACTION_NAMES),
    cmd_name = ProtoField.string("ncsp.command.name", "Parameter"),
    cmd_value = ProtoField.double("ncsp.command.value", "Value"),
    cmd_mode = ProtoField.uint8("ncsp.command.mode", "Control mode", base.DEC),
    cmd_strategy = ProtoField.string("ncsp.command.strategy", "Strategy"),
    cmd_reference = ProtoField.uint64("ncsp.command.references", "Set-points", base.DEC),
    cmd_reference_value = ProtoField.double("ncsp.command.reference", "Set-point"),
    cmd_channel = ProtoField.uint8("ncsp.command.channel", "Servo channel", base.DEC),
    cmd_gain = ProtoField.double("ncsp.command.gain", "Gain (K_P, K_I, K_D)"),
    ack_id = ProtoField.uint32("ncsp.ack.id", "Command id", base.DEC),
    ack_tick = ProtoField.uint64("ncsp.ack.effective_tick", "Effective tick", base.DEC),
    ack_outcome = ProtoField.uint32("ncsp.ack.outcome", "Outcome", base.DEC, OUTCOME_NAMES),
    ack_reason = ProtoField.string("ncsp.ack.reason", "Reason"),
    -- RunControlAck
    run_ack_seq = ProtoField.uint32("ncsp.run_ack.seq", "Sequence number of the copy answered", base.DEC),
    run_ack_state = ProtoField.uint32("ncsp.run_ack.state", "Node state", base.DEC, NODE_STATE_NAMES),
    -- Telemetry
    tm_epoch_offset = ProtoField.int64("ncsp.telemetry.epoch_offset", "Epoch, offset from send time (ns)", base.DEC),
    tm_epoch = ProtoField.int64("ncsp.telemetry.epoch", "Epoch, step 0 (reference, ns)", base.DEC),
    tm_law = ProtoField.string("ncsp.telemetry.law", "Law"),
    tm_points = ProtoField.uint64("ncsp.telemetry.points", "Points", base.DEC),
    tm_point_k = ProtoField.uint64("ncsp.telemetry.point.k", "Tick k", base.DEC),
    tm_point_at = ProtoField.int64("ncsp.telemetry.point.at", "At (reference, ns)", base.DEC),
    tm_y = ProtoField.double("ncsp.telemetry.point.y", "y"),
    tm_r = ProtoField.double("ncsp.telemetry.point.r", "r"),
    tm_u = ProtoField.double("ncsp.telemetry.point.u", "u"),
    tm_tau_sc = ProtoField.int64("ncsp.telemetry.point.tau_sc", "tau_sc (ns)", base.DEC),
    tm_tau_ca = ProtoField.int64("ncsp.telemetry.point.tau_ca", "tau_ca (ns)", base.DEC),
    tm_samples_lost = ProtoField.uint64("ncsp.telemetry.samples_lost", "Samples lost", base.DEC),
    tm_plans_lost = ProtoField.uint64("ncsp.telemetry.plans_lost", "Plans lost", base.DEC),
    tm_lateness_p99 = ProtoField.uint64("ncsp.telemetry.lateness_p99", "Lateness p99, last second (ns)", base.DEC),
    tm_deadline_misses = ProtoField.uint64("ncsp.telemetry.deadline_misses", "Deadline misses", base.DEC),
    tm_sync_bound = ProtoField.uint64("ncsp.telemetry.sync_bound", "Clock-sync bound (ns)", base.DEC),
    tm_dropped = ProtoField.uint64("ncsp.telemetry.dropped", "Windows dropped by the sender", base.DEC),
    -- ServoState
    servo_ticks = ProtoField.uint64("ncsp.servo.ticks", "Ticks", base.DEC),
    servo_k = ProtoField.uint64("ncsp.servo.k", "Tick k", base.DEC),
    servo_channels = ProtoField.uint64("ncsp.servo.channels", "Channels", base.DEC),
    servo_r = ProtoField.double("ncsp.servo.r", "r"),
    servo_y = ProtoField.double("ncsp.servo.y", "y"),
    servo_y_m = ProtoField.double("ncsp.servo.y_m", "y_m"),
    servo_gain = ProtoField.double("ncsp.servo.gain", "Gain in force (K_P, K_I, K_D)"),
    servo_mrfc = ProtoField.bool("ncsp.servo.mrfc", "MRFC engaged"),
    tm_params = ProtoField.uint64("ncsp.telemetry.parameters", "Law parameters", base.DEC),
    tm_param_name = ProtoField.string("ncsp.telemetry.parameter.name", "Parameter"),
    tm_param_value = ProtoField.double("ncsp.telemetry.parameter.value", "Value"),
    tm_sup_mode = ProtoField.uint8("ncsp.telemetry.supervision.mode", "Supervisory mode", base.DEC),
    tm_sup_model = ProtoField.double("ncsp.telemetry.supervision.model", "Reference model y_m"),
    tm_sup_gain = ProtoField.double("ncsp.telemetry.supervision.gain", "Gain (K_P, K_I, K_D)"),
    tm_sup_refused = ProtoField.uint64("ncsp.telemetry.supervision.refused", "Safety refusals", base.DEC),
    tm_sup_fallbacks = ProtoField.uint64("ncsp.telemetry.supervision.fallbacks", "Safety fallbacks", base.DEC),
    tm_sup_latched = ProtoField.uint8("ncsp.telemetry.supervision.latched", "Fallback latched", base.DEC),
    tm_attr_output = ProtoField.uint8("ncsp.telemetry.attributes.output", "Attributes of output", base.DEC),
    tm_attr_step_k = ProtoField.uint64("ncsp.telemetry.attributes.step_k", "Step at tick", base.DEC),
    tm_attr_value = ProtoField.double("ncsp.telemetry.attributes.value", "Target, rise, settling, overshoot, offset"),
    tm_attr_peak = ProtoField.double("ncsp.telemetry.attributes.peak_time", "Peak time (s)"),
    -- ActuatorTelemetry
    at_epoch_offset = ProtoField.int64("ncsp.actuator_telemetry.epoch_offset", "Epoch, offset from send time (ns)", base.DEC),
    at_epoch = ProtoField.int64("ncsp.actuator_telemetry.epoch", "Epoch, step 0 (reference, ns)", base.DEC),
    at_state = ProtoField.string("ncsp.actuator_telemetry.state", "State"),
    at_points = ProtoField.uint64("ncsp.actuator_telemetry.points", "Points", base.DEC),
    at_point_k = ProtoField.uint64("ncsp.actuator_telemetry.point.k", "Step k", base.DEC),
    at_point_at = ProtoField.int64("ncsp.actuator_telemetry.point.at", "At (reference, ns)", base.DEC),
    at_applied = ProtoField.double("ncsp.actuator_telemetry.point.applied", "Applied"),
    at_source = ProtoField.uint32("ncsp.actuator_telemetry.point.source", "Source", base.DEC, SOURCE_NAMES),
    at_buffer_depth = ProtoField.uint32("ncsp.actuator_telemetry.point.buffer_depth", "Buffer depth", base.DEC),
    at_steps_left = ProtoField.uint32("ncsp.actuator_telemetry.point.steps_left", "Steps left", base.DEC),
    at_fallback_ticks = ProtoField.uint64("ncsp.actuator_telemetry.fallback_ticks", "Fallback ticks", base.DEC),
    at_hold_ticks = ProtoField.uint64("ncsp.actuator_telemetry.hold_ticks", "Hold ticks", base.DEC),
    at_underruns = ProtoField.uint64("ncsp.actuator_telemetry.underruns", "Underruns", base.DEC),
    at_watchdog_trips = ProtoField.uint64("ncsp.actuator_telemetry.watchdog_trips", "Watchdog trips", base.DEC),
    at_watchdog_left = ProtoField.int64("ncsp.actuator_telemetry.watchdog_left", "Watchdog time left (ns)", base.DEC),
    at_lateness_p99 = ProtoField.uint64("ncsp.actuator_telemetry.lateness_p99", "Lateness p99, last second (ns)", base.DEC),
    at_deadline_misses = ProtoField.uint64("ncsp.actuator_telemetry.deadline_misses", "Deadline misses", base.DEC),
    at_sync_bound = ProtoField.uint64("ncsp.actuator_telemetry.sync_bound", "Clock-sync bound (ns)", base.DEC),
    at_dropped = ProtoField.uint64("ncsp.actuator_telemetry.dropped", "Telemetry dropped by the sender", base.DEC),
}

local E = {
    malformed = ProtoExpert.new("ncsp.malformed", "Malformed ncs packet", expert.group.MALFORMED, expert.severity.ERROR),
    non_finite = ProtoExpert.new("ncsp.non_finite", "Non-finite value", expert.group.MALFORMED, expert.severity.ERROR),
    unauthenticated = ProtoExpert.new("ncsp.unauthenticated", "Not authenticated", expert.group.SECURITY, expert.severity.NOTE),
    snapped = ProtoExpert.new("ncsp.snapped", "Capture cut short", expert.group.UNDECODED, expert.severity.NOTE),
    bug = ProtoExpert.new("ncsp.dissector_bug", "Dissector bug", expert.group.UNDECODED, expert.severity.WARN),
}

ncs_proto.fields = F
ncs_proto.experts = E

local DF = {
    magic = ProtoField.uint8("ncsdaq.magic", "Magic", base.HEX),
    version = ProtoField.uint8("ncsdaq.version", "Version", base.DEC),
    flags = ProtoField.uint8("ncsdaq.flags", "Flags", base.HEX),
    flag_tag = ProtoField.bool("ncsdaq.flags.tag", "Tag present", 8, nil, 0x01),
    flag_reserved = ProtoField.uint8("ncsdaq.flags.reserved", "Reserved", base.HEX, nil, 0xFE),
    client = ProtoField.uint16("ncsdaq.client", "Client node", base.DEC),
    client_name = ProtoField.string("ncsdaq.client.name", "Client name"),
    direction = ProtoField.string("ncsdaq.direction", "Direction"),
    request = ProtoField.uint32("ncsdaq.request", "Request", base.DEC, DAQ_REQUEST_NAMES),
    reply = ProtoField.uint32("ncsdaq.reply", "Reply", base.DEC, DAQ_REPLY_NAMES),
    id = ProtoField.uint32("ncsdaq.id", "Request id", base.DEC),
    ack = ProtoField.bool("ncsdaq.ack", "Acknowledge"),
    input_count = ProtoField.uint64("ncsdaq.inputs", "Inputs", base.DEC),
    input = ProtoField.double("ncsdaq.input", "Input"),
    output_channels = ProtoField.uint16("ncsdaq.output_channels", "Output channels", base.DEC),
    input_channels = ProtoField.uint16("ncsdaq.input_channels", "Input channels", base.DEC),
    plant_time = ProtoField.int64("ncsdaq.plant_time", "Plant time (reference, ns)", base.DEC),
    value_count = ProtoField.uint64("ncsdaq.values", "Values", base.DEC),
    value = ProtoField.double("ncsdaq.value", "Value"),
    refusal = ProtoField.uint32("ncsdaq.refusal", "Refusal", base.DEC, DAQ_REFUSAL_NAMES),
    expected = ProtoField.uint16("ncsdaq.refusal.expected", "Plant inputs", base.DEC),
    got = ProtoField.uint16("ncsdaq.refusal.got", "Values in the write", base.DEC),
    index = ProtoField.uint16("ncsdaq.refusal.index", "Index of the non-finite input", base.DEC),
    tag = ProtoField.bytes("ncsdaq.tag", "Tag (keyed BLAKE3, link key, not verified)"),
    undecoded = ProtoField.bytes("ncsdaq.undecoded", "Undecoded bytes"),
    refused = ProtoField.string("ncsdaq.refused", "Receivers refuse it"),
}

local DE = {
    malformed = ProtoExpert.new("ncsdaq.malformed", "Malformed virtual DAQ datagram", expert.group.MALFORMED, expert.severity.ERROR),
    refused_write = ProtoExpert.new("ncsdaq.refused_write", "The plant refuses this write", expert.group.PROTOCOL, expert.severity.WARN),
    failed_channel = ProtoExpert.new("ncsdaq.non_finite_output", "Non-finite output (a failed channel)", expert.group.PROTOCOL, expert.severity.NOTE),
    unauthenticated = ProtoExpert.new("ncsdaq.unauthenticated", "Not authenticated", expert.group.SECURITY, expert.severity.NOTE),
    snapped = ProtoExpert.new("ncsdaq.snapped", "Capture cut short", expert.group.UNDECODED, expert.severity.NOTE),
    bug = ProtoExpert.new("ncsdaq.dissector_bug", "Dissector bug", expert.group.UNDECODED, expert.severity.WARN),
}

daq_proto.fields = DF
daq_proto.experts = DE

local HF = {
    magic = ProtoField.string("ncshop.magic", "Magic"),
    version = ProtoField.uint8("ncshop.version", "Version", base.DEC),
    flags = ProtoField.uint8("ncshop.flags", "Flags", base.HEX),
    reverse = ProtoField.bool("ncshop.flags.reverse", "Reverse direction", 8, nil, 0x01),
    bounces_left = ProtoField.uint16("ncshop.bounces_left", "Bounces left", base.DEC),
    flow = ProtoField.uint16("ncshop.flow", "Flow", base.DEC),
    addr_kind = ProtoField.uint8("ncshop.addr_kind", "End address kind", base.DEC, { [4] = "IPv4", [6] = "IPv6" }),
    end_ipv4 = ProtoField.ipv4("ncshop.end_ipv4", "End node address"),
    end_ipv6 = ProtoField.ipv6("ncshop.end_ipv6", "End node address"),
    end_port = ProtoField.uint16("ncshop.end_port", "End node port", base.DEC),
    payload = ProtoField.bytes("ncshop.payload", "Payload"),
    refused = ProtoField.string("ncshop.refused", "Relay hops refuse it"),
}

local HE = {
    malformed = ProtoExpert.new("ncshop.malformed", "Malformed hop header", expert.group.MALFORMED, expert.severity.ERROR),
    bug = ProtoExpert.new("ncshop.dissector_bug", "Dissector bug", expert.group.UNDECODED, expert.severity.WARN),
}

hop_proto.fields = HF
hop_proto.experts = HE

ncs_proto.prefs.udp_ports = Pref.range("UDP ports", "",
    "UDP ports on which every datagram is dissected as ncs (the heuristic finds ncs packets on any port)", 65535)
daq_proto.prefs.udp_ports = Pref.range("UDP ports", "",
    "UDP ports on which every datagram is dissected as virtual DAQ (the heuristic finds them on any port)", 65535)
daq_proto.prefs.server_port = Pref.uint("Server UDP port", 0,
    "The plant's DAQ port, which tells requests from replies; 0: tell them by their bodies")
hop_proto.prefs.udp_ports = Pref.range("UDP ports", "",
    "UDP ports on which every datagram is dissected as a relay hop packet (the heuristic finds them on any port)", 65535)

------------------------------------------------------------------------------------ helpers

-- A stand-in for a tree item that ignores everything: lets a decoder run as a dry run.
local NULL_TREE = {}
do
    local function ignore() return NULL_TREE end
    setmetatable(NULL_TREE, { __index = function() return ignore end })
end

-- The text of a double: the shortest of %.15g and %.17g that reads back exactly.
local function fmt_f64(v)
    if v ~= v then return "NaN" end
    if v == math.huge then return "inf" end
    if v == -math.huge then return "-inf" end
    local s = string.format("%.15g", v)
    if tonumber(s) ~= v then s = string.format("%.17g", v) end
    return s
end

local function is_finite(v)
    return v == v and v ~= math.huge and v ~= -math.huge
end

-- Nanoseconds (Int64) as seconds with nine decimals, exactly.
local function fmt_ns(ns)
    local negative = ns < Int64(0)
    local magnitude = UInt64(ns)
    if negative then magnitude = UInt64(0) - magnitude end
    local secs = magnitude / UInt64(1000000000)
    local frac = magnitude % UInt64(1000000000)
    return string.format("%s%s.%09d s", negative and "-" or "", tostring(secs), frac:tonumber())
end

-- (a + b) modulo 2^64 for Int64 a and b, as an Int64: how the receivers add an offset to the
-- header's send time.
local function add_wrapping(a, b)
    return Int64(UInt64(a) + UInt64(b))
end

local function node_label(id)
    local name = NODE_NAMES[id]
    if name then return string.format("%d (%s)", id, name) end
    return tostring(id)
end

-- Shows `id` with its name, when it has a fixed one, as a generated string field.
local function add_node(tree, field, name_field, range, id)
    local item = tree:add_le(field, range)
    local name = NODE_NAMES[id]
    if name then
        item:append_text(" (" .. name .. ")")
        tree:add(name_field, range, name):set_generated()
    end
end

------------------------------------------------------------------------ refusals and cursor

-- A decode's outcome: the first reason the receivers would refuse the datagram (its text), and
-- whether decoding had to stop. `fail` records a reason and stops (raises STOP, caught by the
-- dissector); `flag` records one and goes on, so that the rest of the packet is still shown.
local STOP = {}

local function new_state(root, expert_malformed)
    return { root = root, reason = nil, expert = expert_malformed }
end

-- Records `message` (the first one is the reason) with an expert info on `range` (a TvbRange,
-- or the TreeItem of the offending value); `refusal`
-- marks a well-formed datagram that the receiver refuses (the default: a malformed one).
local function flag(state, message, range, expert_info, refusal)
    if state.reason == nil then
        state.reason = message
        state.label = refusal and "Refused" or "Malformed"
    end
    local e = expert_info or state.expert
    if range == nil then
        state.root:add_proto_expert_info(e, message)
    elseif typeof(range) == "TreeItem" then
        range:add_proto_expert_info(e, message)
    else
        state.root:add_tvb_expert_info(e, range, message)
    end
end

local function fail(state, message, range)
    flag(state, message, range)
    state.stopped = true
    error(STOP, 0)
end

-- A reader of postcard values over tvb[pos, limit), failing into `state` as the Rust
-- `BodyReader` does: an end of data is "packet truncated in FIELD", a bad encoding "invalid
-- value in field FIELD".
local Cursor = {}
Cursor.__index = Cursor

local function new_cursor(tvb, pos, limit, state)
    return setmetatable({ tvb = tvb, pos = pos, limit = limit, state = state }, Cursor)
end

function Cursor:remaining()
    return self.limit - self.pos
end

function Cursor:range_from(start)
    if self.pos > start then return self.tvb(start, self.pos - start) end
    if start < self.limit then return self.tvb(start, 1) end
    return nil
end

function Cursor:truncated(field, start)
    fail(self.state, "packet truncated in " .. field, self:range_from(start))
end

function Cursor:invalid(field, start)
    fail(self.state, "invalid value in field " .. field, self:range_from(start))
end

-- An unsigned LEB128 varint of a `bits`-bit integer (16, 32 or 64): at most ceil(bits / 7)
-- bytes, and the last of that many at most 2^(bits mod 7) - 1, as postcard checks. Gives the
-- value as a UInt64 and its byte range.
function Cursor:varint(field, bits)
    local max_bytes = math.ceil(bits / 7)
    local last_max = 2 ^ (bits % 7) - 1
    local start = self.pos
    local value = UInt64(0)
    for i = 0, max_bytes - 1 do
        if self.pos >= self.limit then self:truncated(field, start) end
        local b = self.tvb(self.pos, 1):uint()
        self.pos = self.pos + 1
        if b < 128 then
            if i == max_bytes - 1 and b > last_max then self:invalid(field, start) end
            value = value + UInt64(b):lshift(7 * i)
            return value, self.tvb(start, self.pos - start)
        end
        value = value + UInt64(b - 128):lshift(7 * i)
    end
    self:invalid(field, start)
end

-- A zig-zag varint i64, as an Int64.
function Cursor:zigzag(field)
    local u, range = self:varint(field, 64)
    local half = Int64(u:rshift(1))
    if u:band(UInt64(1)):tonumber() == 1 then
        return -half - 1, range
    end
    return half, range
end

-- One raw byte (postcard's u8).
function Cursor:u8(field)
    if self.pos >= self.limit then self:truncated(field, self.pos) end
    local range = self.tvb(self.pos, 1)
    self.pos = self.pos + 1
    return range:uint(), range
end

-- A postcard option's tag: 0 none, 1 some; anything else is invalid.
function Cursor:option(field)
    local start = self.pos
    local tag, range = self:u8(field)
    if tag > 1 then self:invalid(field, start) end
    return tag == 1, range
end

-- A postcard bool: 0 or 1.
function Cursor:bool(field)
    local start = self.pos
    local b, range = self:u8(field)
    if b > 1 then self:invalid(field, start) end
    return b == 1, range
end

function Cursor:f64(field)
    if self:remaining() < 8 then self:truncated(field, self.pos) end
    local range = self.tvb(self.pos, 8)
    self.pos = self.pos + 8
    return range:le_float(), range
end

-- A list length, refused when over `max` ("field F has N elements, at most M allowed", before
-- any element is read) or when the rest of the body cannot hold N f64 values.
function Cursor:f64_len(field, max)
    local start = self.pos
    local n, range = self:varint(field, 64)
    if n > UInt64(max) then
        fail(self.state, string.format("field %s has %s elements, at most %d allowed", field, tostring(n), max), range)
    end
    local count = n:tonumber()
    if self:remaining() < count * 8 then self:truncated(field, start) end
    return count, n, range
end

------------------------------------------------------------------------------ ncs bodies

-- f64 list values under `tree`, non-finite ones flagged (the first is the refusal reason).
local function add_f64_values(c, tree, field, value_field, count, index_base, what)
    local values = {}
    for i = 0, count - 1 do
        local v, range = c:f64(field)
        local item = tree:add(value_field, range, v)
        values[#values + 1] = v
        if not is_finite(v) then
            item:append_text(" (refused: " .. what .. " must be finite)")
            flag(c.state, string.format("non-finite value in field %s at index %d", field, index_base + i), item, E.non_finite)
        end
    end
    return values
end

local function f64_list_text(values)
    local parts = {}
    for i = 1, #values do parts[i] = fmt_f64(values[i]) end
    return table.concat(parts, ", ")
end

local function body_sensor(c, tree, header_time)
    local k, kr = c:varint("k", 64)
    tree:add(F.k, kr, k)
    local off, offr = c:zigzag("sampled_offset_ns")
    tree:add(F.sampled_offset, offr, off)
    local at = add_wrapping(header_time, off)
    tree:add(F.sampled_at, offr, at):append_text(" (" .. fmt_ns(at) .. ")"):set_generated()
    local count, n, nr = c:f64_len("outputs", MAX_OUTPUTS)
    local sub = tree:add(F.outputs, nr, n)
    local values = add_f64_values(c, sub, "outputs", F.output, count, 0, "outputs")
    sub:append_text(": [" .. f64_list_text(values) .. "]")
    local relayed, rr = c:option("actuator")
    tree:add(F.relayed_present, rr, relayed)
    local text = string.format("k=%s y=[%s]", tostring(k), f64_list_text(values))
    if relayed then
        local step, sr = c:varint("actuator.step", 64)
        tree:add(F.relayed_step, sr, step)
        local acount, an, anr = c:f64_len("actuator.applied", MAX_INPUTS_PER_STEP)
        local asub = tree:add(F.relayed_count, anr, an)
        local applied = add_f64_values(c, asub, "actuator.applied", F.relayed_applied, acount, 0, "applied inputs")
        asub:append_text(": [" .. f64_list_text(applied) .. "]")
        local has_tau, htr = c:option("actuator.tau_ca_ns")
        tree:add(F.relayed_tau_present, htr, has_tau)
        if has_tau then
            local v, r = c:zigzag("actuator.tau_ca_ns")
            tree:add(F.relayed_tau, r, v)
        end
        text = text .. string.format(" relayed u(%s)=[%s]", tostring(step), f64_list_text(applied))
    end
    return text
end

local function body_plan(c, tree)
    local computed_at, car = c:varint("computed_at", 64)
    tree:add(F.computed_at, car, computed_at)
    local lead, leadr = c:varint("lead", 16)
    tree:add(F.lead, leadr, lead:tonumber())
    local first_step = computed_at + lead
    local overflow = first_step < computed_at
    local fsi = tree:add(F.first_step, leadr, first_step):set_generated()
    if overflow then fsi:append_text(" (overflows u64)") end
    local m_start = c.pos
    local m, mr = c:u8("inputs_per_step")
    tree:add(F.inputs_per_step, mr, m)
    if m == 0 or m > MAX_INPUTS_PER_STEP then
        c:invalid("inputs_per_step", m_start)
    end
    local count, n, nr = c:f64_len("inputs", MAX_STEPS * m)
    tree:add(F.values, nr, n)
    local whole_steps = math.floor(count / m)
    tree:add(F.steps, nr, whole_steps):set_generated()
    local index = 0
    for j = 0, math.ceil(count / m) - 1 do
        local width = math.min(m, count - index)
        local step = first_step + UInt64(j)
        local step_tree = tree:add(F.plan_step, c.tvb(c.pos, width * 8), step)
        local values = add_f64_values(c, step_tree, "inputs", F.input, width, index, "inputs")
        step_tree:append_text(": [" .. f64_list_text(values) .. "]")
        index = index + width
    end
    if count == 0 or count % m ~= 0 then
        c:invalid("inputs", nr and nr:offset() or c.pos)
    end
    if overflow then
        fail(c.state, "invalid value in field lead", leadr)
    end
    local last = first_step + UInt64(whole_steps - 1)
    return string.format("computed at %s, steps %s..%s, m=%d", tostring(computed_at), tostring(first_step), tostring(last), m)
end

local function body_report(c, tree)
    local step, sr = c:varint("step", 64)
    tree:add(F.report_step, sr, step)
    local count, n, nr = c:f64_len("applied", MAX_INPUTS_PER_STEP)
    local sub = tree:add(F.applied_count, nr, n)
    local values = add_f64_values(c, sub, "applied", F.applied, count, 0, "applied inputs")
    sub:append_text(": [" .. f64_list_text(values) .. "]")
    local source_start = c.pos
    local source, srcr = c:varint("source", 32)
    tree:add(F.source, srcr, source:tonumber())
    if source > UInt64(3) then c:invalid("source", source_start) end
    local has_plan, hpr = c:option("newest_plan")
    tree:add(F.newest_plan_present, hpr, has_plan)
    local newest = "none"
    if has_plan then
        local v, r = c:varint("newest_plan", 64)
        tree:add(F.newest_plan, r, v)
        newest = tostring(v)
    end
    local has_tau, htr = c:option("tau_ca_ns")
    tree:add(F.tau_ca_present, htr, has_tau)
    if has_tau then
        local v, r = c:zigzag("tau_ca_ns")
        tree:add(F.tau_ca, r, v)
    end
    local depth, dr = c:varint("buffer_depth", 32)
    tree:add(F.buffer_depth, dr, depth:tonumber())
    local received, rr = c:varint("plans_received", 64)
    tree:add(F.plans_received, rr, received)
    local discarded, discr = c:varint("plans_discarded", 64)
    tree:add(F.plans_discarded, discr, discarded)
    local missed, mr = c:varint("slots_missed", 64)
    tree:add(F.slots_missed, mr, missed)
    return string.format("step=%s u=[%s] %s newest plan %s", tostring(step), f64_list_text(values),
        SOURCE_NAMES[source:tonumber()] or "?", newest)
end

local function body_clock_request(c, tree)
    local t1, r = c:zigzag("t1_ns")
    tree:add(F.t1, r, t1)
    return "t1=" .. tostring(t1)
end

local function body_clock_reply(c, tree, header_time)
    local t1, r1 = c:zigzag("t1_ns")
    tree:add(F.t1, r1, t1)
    local o2, r2 = c:zigzag("t2_offset_ns")
    tree:add(F.t2_offset, r2, o2)
    local t2 = add_wrapping(header_time, o2)
    tree:add(F.t2, r2, t2):append_text(" (" .. fmt_ns(t2) .. ")"):set_generated()
    local o3, r3 = c:zigzag("t3_offset_ns")
    tree:add(F.t3_offset, r3, o3)
    local t3 = add_wrapping(header_time, o3)
    tree:add(F.t3, r3, t3):append_text(" (" .. fmt_ns(t3) .. ")"):set_generated()
    return "t1=" .. tostring(t1)
end

local function body_run_control(c, tree)
    local start = c.pos
    local command, cr = c:varint("command", 32)
    local index = command:tonumber()
    tree:add(F.command, cr, index)
    if index == 0 then
        local epoch, er = c:zigzag("epoch_ns")
        tree:add(F.epoch, er, epoch):append_text(" (" .. fmt_ns(epoch) .. ")")
        local period, pr = c:zigzag("period_ns")
        tree:add(F.period, pr, period):append_text(" (" .. fmt_ns(period) .. ")")
        if period <= Int64(0) then
            fail(c.state, "invalid value in field period", pr)
        end
        return "Start epoch=" .. tostring(epoch) .. " period=" .. tostring(period)
    end
    if COMMAND_NAMES[index] == nil or command > UInt64(4) then
        c:invalid("command", start)
    end
    return COMMAND_NAMES[index]
end

-- Whether `s` is well-formed UTF-8 as Rust's `str::from_utf8` takes it (no overlong forms,
-- no surrogates, nothing above U+10FFFF).
local function valid_utf8(s)
    local i, n = 1, #s
    while i <= n do
        local b = s:byte(i)
        local len
        if b < 0x80 then len = 1
        elseif b >= 0xC2 and b <= 0xDF then len = 2
        elseif b >= 0xE0 and b <= 0xEF then len = 3
        elseif b >= 0xF0 and b <= 0xF4 then len = 4
        else return false end
        if i + len - 1 > n then return false end
        if len > 1 then
            local b2 = s:byte(i + 1)
            local lo, hi = 0x80, 0xBF
            if b == 0xE0 then lo = 0xA0 elseif b == 0xED then hi = 0x9F
            elseif b == 0xF0 then lo = 0x90 elseif b == 0xF4 then hi = 0x8F end
            if b2 < lo or b2 > hi then return false end
            for j = i + 2, i + len - 1 do
                local bj = s:byte(j)
                if bj < 0x80 or bj > 0xBF then return false end
            end
        end
        i = i + len
    end
    return true
end

-- The law's state and the attributes after a Telemetry's counts (defined below add_str).
local telemetry_state

local function body_telemetry(c, tree, header_time)
    local off, offr = c:zigzag("epoch_offset_ns")
    tree:add(F.tm_epoch_offset, offr, off)
    local epoch = add_wrapping(header_time, off)
    tree:add(F.tm_epoch, offr, epoch):append_text(" (" .. fmt_ns(epoch) .. ")"):set_generated()
    local law_start = c.pos
    local n, lr = c:varint("law", 64)
    if n > UInt64(32) then
        fail(c.state, string.format("field law has %s elements, at most 32 allowed", tostring(n)), lr)
    end
    local len = n:tonumber()
    if c:remaining() < len then c:truncated("law", law_start) end
    local law = ""
    if len > 0 then
        local range = c.tvb(c.pos, len)
        c.pos = c.pos + len
        local raw = range:raw()
        if valid_utf8(raw) then
            law = raw
            tree:add(F.tm_law, range, law)
        else
            -- Shown with its bytes above 0x7F escaped, then refused as the decoder does.
            law = raw:gsub("[\128-\255]", function(ch) return string.format("\\x%02x", ch:byte()) end)
            tree:add(F.tm_law, range, law)
            c:invalid("law", law_start)
        end
    else
        tree:add(F.tm_law, lr, "")
    end
    local pn, pnr = c:varint("points", 64)
    if pn > UInt64(16) then
        fail(c.state, string.format("field points has %s elements, at most 16 allowed", tostring(pn)), pnr)
    end
    tree:add(F.tm_points, pnr, pn)
    local count = pn:tonumber()
    if count == 0 then c:invalid("points", pnr:offset()) end
    for _ = 1, count do
        local k, kr = c:varint("point.k", 64)
        local sub = tree:add(F.tm_point_k, kr, k)
        local aoff, ar = c:zigzag("point.at_offset_ns")
        local at = add_wrapping(header_time, aoff)
        sub:add(F.tm_point_at, ar, at):append_text(" (" .. fmt_ns(at) .. ")")
        local yc = c:f64_len("y", 16)
        local y = add_f64_values(c, sub, "y", F.tm_y, yc, 0, "outputs")
        local rc = c:f64_len("r", 16)
        local r = add_f64_values(c, sub, "r", F.tm_r, rc, 0, "references")
        local uc = c:f64_len("u", 8)
        local u = add_f64_values(c, sub, "u", F.tm_u, uc, 0, "inputs")
        sub:append_text(string.format(": y=[%s] r=[%s] u=[%s]", f64_list_text(y), f64_list_text(r), f64_list_text(u)))
        local has_sc, scr = c:option("tau_sc_ns")
        if has_sc then
            local v, vr = c:zigzag("tau_sc_ns")
            sub:add(F.tm_tau_sc, vr, v)
        end
        local has_ca, car = c:option("tau_ca_ns")
        if has_ca then
            local v, vr = c:zigzag("tau_ca_ns")
            sub:add(F.tm_tau_ca, vr, v)
        end
    end
    local sl, slr = c:varint("samples_lost", 64)
    tree:add(F.tm_samples_lost, slr, sl)
    local pl, plr = c:varint("plans_lost", 64)
    tree:add(F.tm_plans_lost, plr, pl)
    local p99, p99r = c:varint("lateness_p99_ns", 64)
    tree:add(F.tm_lateness_p99, p99r, p99)
    local dm, dmr = c:varint("deadline_misses", 64)
    tree:add(F.tm_deadline_misses, dmr, dm)
    local has_bound, _ = c:option("sync_bound_ns")
    if has_bound then
        local v, vr = c:varint("sync_bound_ns", 64)
        tree:add(F.tm_sync_bound, vr, v)
    end
    local dr_v, drr = c:varint("dropped", 64)
    tree:add(F.tm_dropped, drr, dr_v)
    telemetry_state(c, tree)
    return string.format("law %s, %d points, lost %s/%s", law, count, tostring(sl), tostring(pl))
end

-- A postcard str of at most `max` bytes of UTF-8, as the Rust `BodyReader::str` reads it.
local function add_str(c, tree, field, pf, max)
    local start = c.pos
    local n, lr = c:varint(field, 64)
    if n > UInt64(max) then
        fail(c.state, string.format("field %s has %s elements, at most %d allowed", field, tostring(n), max), lr)
    end
    local len = n:tonumber()
    if c:remaining() < len then c:truncated(field, start) end
    if len == 0 then
        tree:add(pf, lr, "")
        return ""
    end
    local range = c.tvb(c.pos, len)
    c.pos = c.pos + len
    local raw = range:raw()
    if valid_utf8(raw) then
        tree:add(pf, range, raw)
        return raw
    end
    local shown = raw:gsub("[\128-\255]", function(ch) return string.format("\\x%02x", ch:byte()) end)
    tree:add(pf, range, shown)
    c:invalid(field, start)
end

telemetry_state = function(c, tree)
    local has_params, _ = c:option("parameters")
    if has_params then
        local n, nr = c:varint("parameters", 64)
        if n > UInt64(24) then
            fail(c.state, string.format("field parameters has %s elements, at most 24 allowed", tostring(n)), nr)
        end
        tree:add(F.tm_params, nr, n)
        for _ = 1, n:tonumber() do
            add_str(c, tree, "parameter.name", F.tm_param_name, 32)
            add_f64_values(c, tree, "parameter.value", F.tm_param_value, 1, 0, "values")
        end
    end
    local has_sup, _ = c:option("supervision")
    if has_sup then
        local n, nr = c:varint("supervision.mode", 64)
        if n > UInt64(16) then
            fail(c.state, string.format("field supervision.mode has %s elements, at most 16 allowed", tostring(n)), nr)
        end
        for _ = 1, n:tonumber() do
            local m, mr = c:u8("supervision.mode")
            tree:add(F.tm_sup_mode, mr, m)
        end
        local mc = c:f64_len("supervision.model", 16)
        add_f64_values(c, tree, "supervision.model", F.tm_sup_model, mc, 0, "values")
        local gn, gnr = c:varint("supervision.gains", 64)
        if gn > UInt64(16) then
            fail(c.state, string.format("field supervision.gains has %s elements, at most 16 allowed", tostring(gn)), gnr)
        end
        for i = 0, gn:tonumber() - 1 do
            add_f64_values(c, tree, "supervision.gains", F.tm_sup_gain, 3, 3 * i, "gains")
        end
        local rf, rfr = c:varint("supervision.refused", 64)
        tree:add(F.tm_sup_refused, rfr, rf)
        local fb, fbr = c:varint("supervision.fallbacks", 64)
        tree:add(F.tm_sup_fallbacks, fbr, fb)
        local latched, lr = c:bool("supervision.latched")
        tree:add(F.tm_sup_latched, lr, latched and 1 or 0)
    end
    local an, anr = c:varint("attributes", 64)
    if an > UInt64(16) then
        fail(c.state, string.format("field attributes has %s elements, at most 16 allowed", tostring(an)), anr)
    end
    for _ = 1, an:tonumber() do
        local o, orange = c:u8("attributes.output")
        local sub = tree:add(F.tm_attr_output, orange, o)
        local k, kr = c:varint("attributes.step_k", 64)
        sub:add(F.tm_attr_step_k, kr, k)
        add_f64_values(c, sub, "attributes", F.tm_attr_value, 5, 0, "attributes")
        local has_peak, _ = c:option("attributes.peak_time_s")
        if has_peak then
            add_f64_values(c, sub, "attributes", F.tm_attr_peak, 1, 5, "attributes")
        end
    end
end

local function body_actuator_telemetry(c, tree, header_time)
    local off, offr = c:zigzag("epoch_offset_ns")
    tree:add(F.at_epoch_offset, offr, off)
    local epoch = add_wrapping(header_time, off)
    tree:add(F.at_epoch, offr, epoch):append_text(" (" .. fmt_ns(epoch) .. ")"):set_generated()
    local state = add_str(c, tree, "state", F.at_state, 32)
    local pn, pnr = c:varint("points", 64)
    if pn > UInt64(16) then
        fail(c.state, string.format("field points has %s elements, at most 16 allowed", tostring(pn)), pnr)
    end
    tree:add(F.at_points, pnr, pn)
    local count = pn:tonumber()
    if count == 0 then c:invalid("points", pnr:offset()) end
    for _ = 1, count do
        local k, kr = c:varint("point.k", 64)
        local sub = tree:add(F.at_point_k, kr, k)
        local aoff, ar = c:zigzag("point.at_offset_ns")
        local at = add_wrapping(header_time, aoff)
        sub:add(F.at_point_at, ar, at):append_text(" (" .. fmt_ns(at) .. ")")
        local uc = c:f64_len("applied", 8)
        local u = add_f64_values(c, sub, "applied", F.at_applied, uc, 0, "inputs")
        local source_start = c.pos
        local source, srcr = c:varint("source", 32)
        sub:add(F.at_source, srcr, source:tonumber())
        if source > UInt64(3) then c:invalid("source", source_start) end
        local depth, dr = c:varint("buffer_depth", 32)
        sub:add(F.at_buffer_depth, dr, depth:tonumber())
        local left, lr = c:varint("steps_left", 32)
        sub:add(F.at_steps_left, lr, left:tonumber())
        sub:append_text(string.format(": applied=[%s] %s", f64_list_text(u), SOURCE_NAMES[source:tonumber()] or "?"))
    end
    local fb, fbr = c:varint("fallback_ticks", 64)
    tree:add(F.at_fallback_ticks, fbr, fb)
    local hold, hr = c:varint("hold_ticks", 64)
    tree:add(F.at_hold_ticks, hr, hold)
    local ur, urr = c:varint("underruns", 64)
    tree:add(F.at_underruns, urr, ur)
    local wt, wtr = c:varint("watchdog_trips", 64)
    tree:add(F.at_watchdog_trips, wtr, wt)
    local has_left, _ = c:option("watchdog_left_ns")
    if has_left then
        local v, vr = c:zigzag("watchdog_left_ns")
        tree:add(F.at_watchdog_left, vr, v)
    end
    local p99, p99r = c:varint("lateness_p99_ns", 64)
    tree:add(F.at_lateness_p99, p99r, p99)
    local dm, dmr = c:varint("deadline_misses", 64)
    tree:add(F.at_deadline_misses, dmr, dm)
    local has_bound, _ = c:option("sync_bound_ns")
    if has_bound then
        local v, vr = c:varint("sync_bound_ns", 64)
        tree:add(F.at_sync_bound, vr, v)
    end
    local dr_v, drr = c:varint("dropped", 64)
    tree:add(F.at_dropped, drr, dr_v)
    return string.format("%s, %d points, fallbacks %s, underruns %s", state, count, tostring(fb), tostring(ur))
end

local function body_command(c, tree)
    local id, idr = c:varint("id", 32)
    tree:add(F.cmd_id, idr, id:tonumber())
    local start = c.pos
    local action, ar = c:varint("action", 32)
    if action > UInt64(5) then c:invalid("action", start) end
    local index = action:tonumber()
    tree:add(F.cmd_action, ar, index)
    local detail = ""
    if index == 0 then
        local name = add_str(c, tree, "name", F.cmd_name, 32)
        local v, vr = c:f64("value")
        local item = tree:add(F.cmd_value, vr, v)
        if not is_finite(v) then
            item:append_text(" (refused: the value must be finite)")
            flag(c.state, "non-finite value in field value at index 0", item, E.non_finite)
        end
        detail = " " .. name .. "=" .. fmt_f64(v)
    elseif index == 1 then
        local mode_start = c.pos
        local mode, mr = c:u8("mode")
        tree:add(F.cmd_mode, mr, mode)
        if mode > 4 then c:invalid("mode", mode_start) end
        detail = " " .. tostring(mode)
    elseif index == 2 then
        detail = " " .. add_str(c, tree, "strategy", F.cmd_strategy, 32)
    elseif index == 3 then
        local count, n, nr = c:f64_len("values", 16)
        tree:add(F.cmd_reference, nr, n)
        local values = add_f64_values(c, tree, "values", F.cmd_reference_value, count, 0, "set-points")
        if count == 0 then c:invalid("values", nr:offset()) end
        detail = " [" .. f64_list_text(values) .. "]"
    elseif index == 5 then
        local channel_start = c.pos
        local channel, chr = c:u8("channel")
        tree:add(F.cmd_channel, chr, channel)
        if channel >= 16 then c:invalid("channel", channel_start) end
        if c:remaining() < 24 then c:truncated("gains", c.pos) end
        local gains = add_f64_values(c, tree, "gains", F.cmd_gain, 3, 0, "gains")
        detail = string.format(" channel %d [%s]", channel, f64_list_text(gains))
    end
    return string.format("#%d %s%s", id:tonumber(), ACTION_NAMES[index], detail)
end

-- One finite-checked value shown under `tree`, flagged as the decoder refuses it.
local function add_checked_f64(c, tree, pf, field, index, v, range)
    local item = tree:add(pf, range, v)
    if not is_finite(v) then
        item:append_text(" (refused: must be finite)")
        flag(c.state, string.format("non-finite value in field %s at index %d", field, index), item, E.non_finite)
    end
end

local function body_servo_state(c, tree)
    local tn, tnr = c:varint("ticks", 64)
    if tn > UInt64(16) then
        fail(c.state, string.format("field ticks has %s elements, at most 16 allowed", tostring(tn)), tnr)
    end
    tree:add(F.servo_ticks, tnr, tn)
    local count = tn:tonumber()
    if count == 0 then c:invalid("ticks", tnr:offset()) end
    local first_k, last_k, width = nil, nil, nil
    for _ = 1, count do
        local k_start = c.pos
        local k, kr = c:varint("k", 64)
        local sub = tree:add(F.servo_k, kr, k)
        if last_k ~= nil and k <= last_k then c:invalid("k", k_start) end
        first_k = first_k or k
        last_k = k
        local m_start = c.pos
        local mn, mr = c:varint("channels", 64)
        if mn > UInt64(16) then
            fail(c.state, string.format("field channels has %s elements, at most 16 allowed", tostring(mn)), mr)
        end
        sub:add(F.servo_channels, mr, mn)
        local m = mn:tonumber()
        if m == 0 or (width ~= nil and m ~= width) then c:invalid("channels", m_start) end
        width = width or m
        for _ = 1, m do
            -- Read as the decoder does: the five fields, then their finiteness.
            local r, rr = c:f64("r")
            local y, yr = c:f64("y")
            local has_ym, _ = c:option("y_m")
            local ym, ymr
            if has_ym then ym, ymr = c:f64("y_m") end
            if c:remaining() < 24 then c:truncated("gains", c.pos) end
            local gains = {}
            for g = 1, 3 do gains[g] = { c:f64("gains") } end
            local mrfc, mrfcr = c:bool("mrfc")
            add_checked_f64(c, sub, F.servo_r, "r", 0, r, rr)
            add_checked_f64(c, sub, F.servo_y, "y", 0, y, yr)
            if has_ym then add_checked_f64(c, sub, F.servo_y_m, "y_m", 0, ym, ymr) end
            for g = 1, 3 do add_checked_f64(c, sub, F.servo_gain, "gains", g - 1, gains[g][1], gains[g][2]) end
            sub:add(F.servo_mrfc, mrfcr, mrfc)
        end
    end
    return string.format("ticks %s to %s, %d channel(s)", tostring(first_k), tostring(last_k), width)
end

local function body_command_ack(c, tree)
    local id, idr = c:varint("id", 32)
    tree:add(F.ack_id, idr, id:tonumber())
    local has_tick, _ = c:option("effective_tick")
    local tick_text = "none"
    if has_tick then
        local k, kr = c:varint("effective_tick", 64)
        tree:add(F.ack_tick, kr, k)
        tick_text = tostring(k)
    end
    local start = c.pos
    local outcome, orr = c:varint("outcome", 32)
    if outcome > UInt64(1) then c:invalid("outcome", start) end
    tree:add(F.ack_outcome, orr, outcome:tonumber())
    if outcome:tonumber() == 1 then
        local reason = add_str(c, tree, "reason", F.ack_reason, 120)
        return string.format("#%d Refused: %s", id:tonumber(), reason)
    end
    return string.format("#%d Applied from tick %s", id:tonumber(), tick_text)
end

local function body_run_control_ack(c, tree)
    local seq, sr = c:varint("seq", 32)
    tree:add(F.run_ack_seq, sr, seq:tonumber())
    local command = body_run_control(c, tree)
    local start = c.pos
    local state, str = c:varint("state", 32)
    if state > UInt64(5) then c:invalid("state", start) end
    tree:add(F.run_ack_state, str, state:tonumber())
    start = c.pos
    local outcome, orr = c:varint("outcome", 32)
    if outcome > UInt64(1) then c:invalid("outcome", start) end
    tree:add(F.ack_outcome, orr, outcome:tonumber())
    local state_name = NODE_STATE_NAMES[state:tonumber()]
    if outcome:tonumber() == 1 then
        local reason = add_str(c, tree, "reason", F.ack_reason, 120)
        return string.format("seq %d %s Refused (%s): %s", seq:tonumber(), command, state_name, reason)
    end
    return string.format("seq %d %s Applied: %s", seq:tonumber(), command, state_name)
end

local BODIES = {
    [0x01] = body_sensor,
    [0x02] = body_plan,
    [0x03] = body_report,
    [0x10] = body_clock_request,
    [0x11] = body_clock_reply,
    [0x20] = body_run_control,
    [0x21] = body_command,
    [0x22] = body_command_ack,
    [0x23] = body_run_control_ack,
    [0x30] = body_telemetry,
    [0x31] = body_servo_state,
    [0x32] = body_actuator_telemetry,
}

------------------------------------------------------------------------------ ncs envelope

local function dissect_ncs_inner(tvb, pinfo, root, state, _)
    local len = tvb:len()
    local reported = tvb:reported_len()
    pinfo.cols.protocol = "ncs"
    pinfo.cols.info = "ncs"

    -- 1. lengths (codec order: oversize, header, tag)
    if reported > MAX_PACKET_LEN then
        flag(state, string.format("packet of %d bytes exceeds the %d-byte limit", reported, MAX_PACKET_LEN))
    end
    local fields = {
        { F.magic, 0, 2 }, { F.version, 2, 1 }, { F.kind, 3, 1 }, { F.flags, 4, 1 },
    }
    for _, f in ipairs(fields) do
        if f[2] + f[3] <= len then
            local item = root:add(f[1], tvb(f[2], f[3]))
            if f[1] == F.flags then
                item:add(F.flag_tag, tvb(4, 1))
                item:add(F.flag_reserved, tvb(4, 1))
            end
        end
    end
    if len >= 7 then add_node(root, F.sender, F.sender_name, tvb(5, 2), tvb(5, 2):le_uint()) end
    if len >= 9 then add_node(root, F.destination, F.destination_name, tvb(7, 2), tvb(7, 2):le_uint()) end
    if len >= 13 then root:add_le(F.run_id, tvb(9, 4)) end
    if len >= 17 then root:add_le(F.seq, tvb(13, 4)) end
    if len >= 25 then
        root:add_le(F.send_time, tvb(17, 8)):append_text(" (" .. fmt_ns(tvb(17, 8):le_int64()) .. ")")
    end
    if len >= 9 then
        local kind = tvb(3, 1):uint()
        pinfo.cols.info = string.format("%s %s → %s", KIND_NAMES[kind] or string.format("kind 0x%02x", kind),
            node_label(tvb(5, 2):le_uint()), node_label(tvb(7, 2):le_uint()))
    end
    if len < reported then
        root:add_proto_expert_info(E.snapped, string.format("only %d of %d bytes captured: not decoded", len, reported))
        return
    end
    if len < HEADER_LEN then
        fail(state, "packet truncated in header", len > 0 and tvb(0, len) or nil)
    end
    local flags = tvb(4, 1):uint()
    local tagged = flags % 2 == 1
    if tagged and len < HEADER_LEN + TAG_LEN then
        root:add(F.undecoded, tvb(HEADER_LEN, len - HEADER_LEN))
        fail(state, "packet truncated in tag", len > HEADER_LEN and tvb(HEADER_LEN, len - HEADER_LEN) or tvb(4, 1))
    end

    -- 2. magic, version, reserved flags, kind
    local magic = tvb(0, 2)
    if magic:string() ~= "NC" then
        fail(state, string.format("wrong magic [%02x, %02x]", tvb(0, 1):uint(), tvb(1, 1):uint()), magic)
    end
    local version = tvb(2, 1):uint()
    if version ~= VERSION then
        fail(state, "unsupported protocol version " .. version, tvb(2, 1))
    end
    if flags >= 2 then
        fail(state, string.format("reserved flag bits set: 0x%02x", flags), tvb(4, 1))
    end
    local kind = tvb(3, 1):uint()
    local kind_name = KIND_NAMES[kind]
    if kind_name == nil then
        fail(state, string.format("unknown message kind 0x%02x", kind), tvb(3, 1))
    end

    local body_end = tagged and len - TAG_LEN or len
    local body_len = body_end - HEADER_LEN
    local sender = tvb(5, 2):le_uint()
    local destination = tvb(7, 2):le_uint()
    pinfo.cols.info:append(string.format(" seq=%d", tvb(13, 4):le_uint()))
    root:append_text(string.format(", %s, %s → %s", kind_name, node_label(sender), node_label(destination)))
    root:add(F.body_len, body_len > 0 and tvb(HEADER_LEN, body_len) or tvb(0, 0), body_len):set_generated()
    if tagged then
        root:add(F.tag, tvb(body_end, TAG_LEN))
    else
        root:add_proto_expert_info(E.unauthenticated,
            "no tag: receivers that have the run's key refuse it (MissingTag)")
    end

    -- 3. body (receivers check the tag, run, destination, sender, freshness and replay window
    -- first; those need the key and the receiver's state)
    local body_tree = root:add(body_len > 0 and tvb(HEADER_LEN, body_len) or tvb(0, 0), kind_name)
    local c = new_cursor(tvb, HEADER_LEN, body_end, state)
    local ok, summary = pcall(BODIES[kind], c, body_tree, tvb(17, 8):le_int64())
    if not ok then
        if c.pos < body_end then root:add(F.undecoded, tvb(c.pos, body_end - c.pos)) end
        error(summary, 0)
    end
    pinfo.cols.info:append(" " .. summary)
    if c.pos < body_end then
        local count = body_end - c.pos
        local trailing = tvb(c.pos, count)
        root:add(F.undecoded, trailing)
        fail(state, string.format("%d trailing bytes after the body", count), trailing)
    end
end

-- Runs `inner` under pcall; a refusal becomes the generated `refused` field and a note in the
-- Info column, any other error an expert info naming the bug.
local function guarded(inner, proto, refused_field, expert_malformed, expert_bug)
    return function(tvb, pinfo, tree)
        local root = tree:add(proto, tvb())
        local state = new_state(root, expert_malformed)
        local ok, err = pcall(inner, tvb, pinfo, root, state, tree)
        if not ok and err ~= STOP then
            root:add_proto_expert_info(expert_bug, "dissector bug: " .. tostring(err))
        end
        if state.reason then
            root:add(refused_field, tvb(0, 0), state.reason):set_generated()
            pinfo.cols.info:append(" [" .. state.label .. ": " .. state.reason .. "]")
        end
        return tvb:len()
    end
end

local dissect_ncs = guarded(dissect_ncs_inner, ncs_proto, F.refused, E.malformed, E.bug)
ncs_proto.dissector = dissect_ncs

----------------------------------------------------------------------------- virtual DAQ

-- Which side is the DAQ server, learnt from the datagrams that decoded as one or the other:
-- "address:port" -> true. Reset with every new capture.
local daq_servers = {}

local function endpoint(address, port)
    return tostring(address) .. ":" .. tostring(port)
end

local function daq_f64s(c, tree, count_field, value_field, name, what)
    local count, n, nr = c:f64_len(name, DAQ_MAX_CHANNELS)
    local sub = tree:add(count_field, nr, n)
    local values = {}
    for i = 0, count - 1 do
        local v, range = c:f64(name)
        local item = sub:add(value_field, range, v)
        values[#values + 1] = v
        if not is_finite(v) then what(i, item, range) end
    end
    sub:append_text(": [" .. f64_list_text(values) .. "]")
    return values
end

local function daq_request(c, tree)
    local variant, vr = c:varint("request", 32)
    local index = variant:tonumber()
    tree:add(DF.request, vr, index)
    if variant > UInt64(2) then c:invalid("request", vr:offset()) end
    local id, idr = c:varint("id", 32)
    tree:add(DF.id, idr, id:tonumber())
    local text = string.format("%s id=%s", DAQ_REQUEST_NAMES[index], tostring(id))
    if index == 2 then
        local ack, ar = c:bool("ack")
        tree:add(DF.ack, ar, ack)
        local values = daq_f64s(c, tree, DF.input_count, DF.input, "inputs", function(i, item)
            item:append_text(" (not finite)")
            -- Well formed, but the plant refuses it (Refusal::NonFiniteInput), once the whole
            -- datagram has decoded.
            if c.refusal == nil then c.refusal = { string.format("input %d is not finite", i), item } end
        end)
        text = text .. " u=[" .. f64_list_text(values) .. "]"
    end
    return text
end

local function daq_reply(c, tree)
    local variant, vr = c:varint("reply", 32)
    local index = variant:tonumber()
    tree:add(DF.reply, vr, index)
    if variant > UInt64(3) then c:invalid("reply", vr:offset()) end
    local id, idr = c:varint("id", 32)
    tree:add(DF.id, idr, id:tonumber())
    local text = string.format("%s id=%s", DAQ_REPLY_NAMES[index], tostring(id))
    if index == 0 then
        local outputs, or_ = c:varint("outputs", 16)
        tree:add(DF.output_channels, or_, outputs:tonumber())
        local inputs, ir = c:varint("inputs", 16)
        tree:add(DF.input_channels, ir, inputs:tonumber())
        text = text .. string.format(" outputs=%d inputs=%d", outputs:tonumber(), inputs:tonumber())
    elseif index == 1 then
        local t, tr = c:zigzag("plant_time_ns")
        tree:add(DF.plant_time, tr, t):append_text(" (" .. fmt_ns(t) .. ")")
        local values = daq_f64s(c, tree, DF.value_count, DF.value, "values", function(i, item)
            item:add_proto_expert_info(DE.failed_channel,
                string.format("output %d is not finite (a failed channel; the sensor passes it on)", i))
        end)
        text = text .. " y=[" .. f64_list_text(values) .. "]"
    elseif index == 3 then
        local reason_start = c.pos
        local reason, rr = c:varint("reason", 32)
        tree:add(DF.refusal, rr, reason:tonumber())
        if reason > UInt64(1) then c:invalid("reason", reason_start) end
        if reason:tonumber() == 0 then
            local expected, er = c:varint("expected", 16)
            tree:add(DF.expected, er, expected:tonumber())
            local got, gr = c:varint("got", 16)
            tree:add(DF.got, gr, got:tonumber())
            text = text .. string.format(" (the plant has %d inputs, the write had %d)", expected:tonumber(), got:tonumber())
        else
            local i, ixr = c:varint("index", 16)
            tree:add(DF.index, ixr, i:tonumber())
            text = text .. string.format(" (input %d is not finite)", i:tonumber())
        end
    end
    return text
end

-- Runs a DAQ body decoder as a dry run: whether it decodes the whole body, and how far it got.
local function daq_try(decoder, tvb, start, limit)
    local state = new_state(NULL_TREE, DE.malformed)
    local c = new_cursor(tvb, start, limit, state)
    local ok = pcall(decoder, c, NULL_TREE)
    local complete = ok and c.pos == limit
    return complete, ok, c.pos
end

-- Request or reply? The server-port preference if set; else the body: a well-formed body
-- decodes as only one of the two (the variants that share an index differ in their fields).
-- A body that decodes as neither is taken by the endpoint already seen as the server, else as
-- the one it fits further.
local function daq_is_request(tvb, pinfo, start, limit)
    local server = daq_proto.prefs.server_port
    if server ~= 0 then
        if pinfo.dst_port == server then return true, "server port preference" end
        if pinfo.src_port == server then return false, "server port preference" end
    end
    local req_complete, req_ok, req_pos = daq_try(daq_request, tvb, start, limit)
    local rep_complete, rep_ok, rep_pos = daq_try(daq_reply, tvb, start, limit)
    if req_complete ~= rep_complete then return req_complete, "body" end
    if daq_servers[endpoint(pinfo.dst, pinfo.dst_port)] then return true, "server seen earlier" end
    if daq_servers[endpoint(pinfo.src, pinfo.src_port)] then return false, "server seen earlier" end
    if req_ok ~= rep_ok then return req_ok, "body" end
    return req_pos >= rep_pos, "body"
end

local function dissect_daq_inner(tvb, pinfo, root, state, _)
    local len = tvb:len()
    local reported = tvb:reported_len()
    pinfo.cols.protocol = "ncs-daq"
    pinfo.cols.info = "virtual DAQ"
    if reported > DAQ_MAX_PACKET_LEN then
        flag(state, string.format("datagram of %d bytes exceeds %d", reported, DAQ_MAX_PACKET_LEN))
    end
    if len >= 1 then root:add(DF.magic, tvb(0, 1)) end
    if len >= 2 then root:add(DF.version, tvb(1, 1)) end
    if len >= 3 then
        local item = root:add(DF.flags, tvb(2, 1))
        item:add(DF.flag_tag, tvb(2, 1))
        item:add(DF.flag_reserved, tvb(2, 1))
    end
    if len >= 5 then add_node(root, DF.client, DF.client_name, tvb(3, 2), tvb(3, 2):le_uint()) end
    if len < reported then
        root:add_proto_expert_info(DE.snapped, string.format("only %d of %d bytes captured: not decoded", len, reported))
        return
    end
    local short = string.format("datagram of %d bytes is shorter than the header", len)
    if len < 2 then fail(state, short, len > 0 and tvb(0, len) or nil) end
    if tvb(0, 1):uint() ~= DAQ_MAGIC then
        fail(state, string.format("bad magic byte 0x%02x", tvb(0, 1):uint()), tvb(0, 1))
    end
    if tvb(1, 1):uint() ~= DAQ_VERSION then
        fail(state, "unsupported virtual DAQ version " .. tvb(1, 1):uint(), tvb(1, 1))
    end
    if len < DAQ_HEADER_LEN then fail(state, short, tvb(0, len)) end
    local flags = tvb(2, 1):uint()
    if flags >= 2 then
        fail(state, string.format("reserved flag bits set: 0x%02x", flags), tvb(2, 1))
    end
    local tagged = flags == 1
    local client = tvb(3, 2):le_uint()
    if tagged and len < DAQ_HEADER_LEN + TAG_LEN then
        if len > DAQ_HEADER_LEN then root:add(DF.undecoded, tvb(DAQ_HEADER_LEN, len - DAQ_HEADER_LEN)) end
        fail(state, string.format("datagram of %d bytes is too short for the tag its flags announce", len),
            tvb(0, len))
    end
    local body_end = tagged and len - TAG_LEN or len
    if tagged then
        root:add(DF.tag, tvb(body_end, TAG_LEN))
    else
        root:add_proto_expert_info(DE.unauthenticated,
            "no tag: a plant or node that has the run's key refuses it (MissingTag)")
    end
    local is_request, how = daq_is_request(tvb, pinfo, DAQ_HEADER_LEN, body_end)
    local direction = is_request and "request" or "reply"
    root:add(DF.direction, tvb(0, 0), direction):append_text(" (from the " .. how .. ")"):set_generated()
    local body_len = body_end - DAQ_HEADER_LEN
    local body_tree = root:add(body_len > 0 and tvb(DAQ_HEADER_LEN, body_len) or tvb(0, 0),
        is_request and "Request" or "Reply")
    pinfo.cols.info = string.format("%s node %s", is_request and "request from" or "reply to", node_label(client))
    local c = new_cursor(tvb, DAQ_HEADER_LEN, body_end, state)
    local ok, summary = pcall(is_request and daq_request or daq_reply, c, body_tree)
    if not ok then
        if c.pos < body_end then root:add(DF.undecoded, tvb(c.pos, body_end - c.pos)) end
        error(summary, 0)
    end
    pinfo.cols.info:append(": " .. summary)
    if c.pos < body_end then
        local trailing = tvb(c.pos, body_end - c.pos)
        root:add(DF.undecoded, trailing)
        fail(state, string.format("%d trailing bytes after the body", body_end - c.pos), trailing)
    end
    if c.refusal then
        flag(state, c.refusal[1], c.refusal[2], DE.refused_write, true)
    end
    if state.label ~= "Malformed" and not pinfo.visited then
        if is_request then
            daq_servers[endpoint(pinfo.dst, pinfo.dst_port)] = true
        else
            daq_servers[endpoint(pinfo.src, pinfo.src_port)] = true
        end
    end
end

local dissect_daq = guarded(dissect_daq_inner, daq_proto, DF.refused, DE.malformed, DE.bug)
daq_proto.dissector = dissect_daq

function daq_proto.init()
    daq_servers = {}
end

------------------------------------------------------------------------------- hop header

local function dissect_hop_inner(tvb, pinfo, root, state, tree)
    local len = tvb:len()
    pinfo.cols.protocol = "ncs-hop"
    pinfo.cols.info = "relay hop"
    local truncated = "datagram too short for a hop header"
    if len >= 2 then root:add(HF.magic, tvb(0, 2)) end
    if len >= 3 then root:add(HF.version, tvb(2, 1)) end
    if len >= 4 then
        local item = root:add(HF.flags, tvb(3, 1))
        item:add(HF.reverse, tvb(3, 1))
    end
    if len >= 6 then root:add(HF.bounces_left, tvb(4, 2)) end
    if len >= 8 then root:add(HF.flow, tvb(6, 2)) end
    if len >= 9 then root:add(HF.addr_kind, tvb(8, 1)) end
    if len < 9 then fail(state, truncated, len > 0 and tvb(0, len) or nil) end
    if tvb(0, 2):string() ~= "NJ" then fail(state, "no hop-header magic", tvb(0, 2)) end
    local version = tvb(2, 1):uint()
    if version ~= HOP_VERSION then
        fail(state, string.format("hop-header version %d not supported (this relay speaks %d)", version, HOP_VERSION), tvb(2, 1))
    end
    local flags = tvb(3, 1):uint()
    if flags > 1 then fail(state, string.format("unknown hop-header flags 0x%02x", flags), tvb(3, 1)) end
    local kind = tvb(8, 1):uint()
    local addr_len
    if kind == 4 then
        addr_len = 4
    elseif kind == 6 then
        addr_len = 16
    else
        fail(state, "unknown end-address kind " .. kind, tvb(8, 1))
    end
    if len < 9 + addr_len then fail(state, truncated, tvb(0, len)) end
    local address
    if kind == 4 then
        root:add(HF.end_ipv4, tvb(9, 4))
        address = tostring(tvb(9, 4):ipv4())
    else
        root:add(HF.end_ipv6, tvb(9, 16))
        address = "[" .. tostring(tvb(9, 16):ipv6()) .. "]"
    end
    if len < 9 + addr_len + 2 then fail(state, truncated, tvb(0, len)) end
    local port_range = tvb(9 + addr_len, 2)
    root:add(HF.end_port, port_range)
    local header_len = 9 + addr_len + 2
    local reverse = flags == 1
    local summary = string.format("hop %s flow %d, %d bounces left, %s %s:%d", reverse and "reverse" or "forward",
        tvb(6, 2):uint(), tvb(4, 2):uint(), reverse and "to" or "from", address, port_range:uint())
    root:append_text(", " .. summary)
    pinfo.cols.info = summary
    if len > header_len then
        local payload = tvb:range(header_len):tvb()
        root:add(HF.payload, tvb(header_len, len - header_len))
        -- The payload is the end node's datagram, byte for byte: ncs if it looks like it.
        if payload:len() >= 3 and payload(0, 2):string() == "NC" then
            dissect_ncs(payload, pinfo, tree)
            pinfo.cols.info:prepend("[" .. summary .. "] ")
        end
    end
end

local dissect_hop = guarded(dissect_hop_inner, hop_proto, HF.refused, HE.malformed, HE.bug)
hop_proto.dissector = dissect_hop

----------------------------------------------------------------------- registration on UDP

local function heur_ncs(tvb, pinfo, tree)
    if tvb:len() < 3 or tvb(0, 2):string() ~= "NC" or tvb(2, 1):uint() ~= VERSION then return false end
    dissect_ncs(tvb, pinfo, tree)
    return true
end

local function heur_daq(tvb, pinfo, tree)
    if tvb:len() < DAQ_HEADER_LEN + 1 or tvb(0, 1):uint() ~= DAQ_MAGIC or tvb(1, 1):uint() ~= DAQ_VERSION
        or tvb(2, 1):uint() > 1 then
        return false
    end
    dissect_daq(tvb, pinfo, tree)
    return true
end

local function heur_hop(tvb, pinfo, tree)
    if tvb:len() < 3 or tvb(0, 2):string() ~= "NJ" or tvb(2, 1):uint() ~= HOP_VERSION then return false end
    dissect_hop(tvb, pinfo, tree)
    return true
end

ncs_proto:register_heuristic("udp", heur_ncs)
daq_proto:register_heuristic("udp", heur_daq)
hop_proto:register_heuristic("udp", heur_hop)

-- The port preferences: the ranges currently registered, replaced when a preference changes.
local registered = {}

local function register_ports(proto)
    local udp = DissectorTable.get("udp.port")
    local old = registered[proto]
    if old and old ~= "" then udp:remove(old, proto) end
    local ports = tostring(proto.prefs.udp_ports or "")
    if ports ~= "" then udp:add(ports, proto) end
    registered[proto] = ports
end

function ncs_proto.prefs_changed() register_ports(ncs_proto) end
function daq_proto.prefs_changed() register_ports(daq_proto) end
function hop_proto.prefs_changed() register_ports(hop_proto) end
