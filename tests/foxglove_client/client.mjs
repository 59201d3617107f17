// A real Foxglove WebSocket client for the tests: @foxglove/ws-protocol over `ws`, CDR decoded
// and encoded with @foxglove/rosmsg2-serialization from the schemas the server advertises.
//
//   node client.mjs '<json plan>'
//
// Plan: {url, subscribe: ['/gr/state/odom', ...] | '*', dump: [topics to print decoded],
//        duration_s, get_parameters: [names] | null, set_parameters: [{name, value}],
//        set_parameters_at: [{at_s, parameters}], publish: [{topic, schemaName, at_s, message,
//        garbage, repeat}], stall_after_s, resume_after_s, flood: {topic, every_s},
//        truncate_strings_at: N (a dumped string `data` longer than N: its first N characters)}
// Output: one JSON object per line: {event: 'serverInfo' | 'advertise' | 'message' |
//         'parameterValues' | 'published' | 'summary' | 'error', ...}.
import wsProtocol from "@foxglove/ws-protocol";
import rosmsg from "@foxglove/rosmsg";
import serialization from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const { parse } = rosmsg;
const { MessageReader, MessageWriter } = serialization;

const plan = JSON.parse(process.argv[2]);
const out = (obj) =>
  process.stdout.write(
    JSON.stringify(obj, (_k, v) => (typeof v === "bigint" ? Number(v) : v)) + "\n",
  );

// The SDK server speaks `foxglove.sdk.v1`; the npm client asks for `foxglove.websocket.v1`.
// The messages are the same: offer both names.
const ws = new WebSocket(plan.url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const channels = new Map();   // channel id → {topic, reader}
const subs = new Map();       // subscription id → channel id
const counts = {};
const t0 = Date.now();
let stalled = false;

function summarize(topic, msg) {
  const cut = plan.truncate_strings_at;
  if (cut && typeof msg.data === "string" && msg.data.length > cut) {
    // a long std_msgs/String: its head and length (a line of tens of KB can be cut at exit)
    return { ...msg, data: msg.data.slice(0, cut), data_length: msg.data.length };
  }
  if (msg.markers) {
    return {
      markers: msg.markers.map((m) => ({
        ns: m.ns, id: m.id, type: m.type, action: m.action, frame_id: m.header.frame_id,
        points: m.points.length, first: m.points[0] ?? null,
      })),
    };
  }
  return msg;
}

client.on("open", () => out({ event: "open" }));
client.on("error", (e) => out({ event: "error", message: String(e?.message ?? e) }));
client.on("close", () => out({ event: "close" }));
client.on("serverInfo", (info) => {
  out({ event: "serverInfo", name: info.name, capabilities: info.capabilities,
        supportedEncodings: info.supportedEncodings ?? [] });
  if (plan.get_parameters) {
    client.getParameters(plan.get_parameters, "get1");
  }
  if (plan.set_parameters?.length) {
    setTimeout(() => client.setParameters(plan.set_parameters, "set1"), 300);
  }
  for (const [i, req] of (plan.set_parameters_at ?? []).entries()) {
    setTimeout(() => client.setParameters(req.parameters, `set_at${i}`), req.at_s * 1000);
  }
  for (const p of plan.publish ?? []) {
    setTimeout(() => publish(p), (p.at_s ?? 0) * 1000);
  }
});
client.on("time", (t) => { counts.__time = (counts.__time ?? 0) + 1; lastTime = t.timestamp; });
let lastTime = 0n;
client.on("advertise", (list) => {
  out({ event: "advertise", channels: list.map((c) => ({
    id: c.id, topic: c.topic, encoding: c.encoding, schemaName: c.schemaName,
    schemaEncoding: c.schemaEncoding, schema: c.schema })) });
  for (const c of list) {
    let reader = null;
    try {
      reader = new MessageReader(parse(c.schema, { ros2: true }));
    } catch (e) {
      out({ event: "error", topic: c.topic, message: `schema: ${e.message}` });
    }
    channels.set(c.id, { topic: c.topic, reader });
    if (plan.subscribe === "*" || (plan.subscribe ?? []).includes(c.topic)) {
      subs.set(client.subscribe(c.id), c.id);
      // foxglove-sdk 0.30 can log "attempted to subscribe to unknown channel" for a subscribe
      // that races the channel's advertisement, and then sends nothing on it: subscribe once
      // more if the channel stayed silent (what a user of the app does by toggling the topic)
      setTimeout(() => {
        if (counts[c.topic] || stalled) return;
        for (const [subId, chId] of subs) {
          if (chId === c.id) { client.unsubscribe(subId); subs.delete(subId); }
        }
        subs.set(client.subscribe(c.id), c.id);
        out({ event: "resubscribed", topic: c.topic });
      }, 2000);
    }
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const ch = channels.get(subs.get(subscriptionId));
  if (!ch) return;
  counts[ch.topic] = (counts[ch.topic] ?? 0) + 1;
  if ((plan.dump ?? []).includes(ch.topic) && ch.reader) {
    try {
      const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
      out({ event: "message", topic: ch.topic, log_time: timestamp, wall_ms: Date.now(),
            msg: summarize(ch.topic, ch.reader.readMessage(bytes)) });
    } catch (e) {
      out({ event: "error", topic: ch.topic, message: `decode: ${e.message}` });
    }
  }
});
client.on("parameterValues", (ev) => out({ event: "parameterValues", id: ev.id ?? null,
                                             parameters: ev.parameters }));

function publish(p) {
  const id = client.advertise({ topic: p.topic, encoding: "cdr", schemaName: p.schemaName });
  setTimeout(() => {
    let bytes;
    if (p.garbage) {
      bytes = new Uint8Array([0xde, 0xad, 0xbe, 0xef, 0x01]);
    } else {
      const def = p.schema ?? [...channels.values()].find((c) => c.topic === p.topic)?.schema;
      const msgdef = def ?? schemaFor(p.schemaName);
      bytes = new MessageWriter(parse(msgdef, { ros2: true })).writeMessage(p.message);
    }
    for (let i = 0; i < (p.repeat ?? 1); i++) client.sendMessage(id, bytes);
    out({ event: "published", topic: p.topic, garbage: !!p.garbage, bytes: bytes.length,
          server_time: lastTime });
  }, 200);
}

function schemaFor(name) {
  const known = { "std_msgs/msg/Bool": "bool data\n" };
  if (!(name in known)) throw new Error(`no schema for ${name}`);
  return known[name];
}

if (plan.stall_after_s != null) {
  setTimeout(() => {
    // stop reading: the socket's receive buffer fills and the server's queue for us with it
    ws._socket.pause();
    stalled = true;
    out({ event: "stalled", wall_ms: Date.now() });
  }, plan.stall_after_s * 1000);
}
if (plan.resume_after_s != null) {
  setTimeout(() => {
    ws._socket.resume();
    stalled = false;
    out({ event: "resumed", wall_ms: Date.now() });
  }, plan.resume_after_s * 1000);
}
if (plan.flood) {
  // while stalled, keep re-subscribing a large latched topic: the server re-sends it each time
  setInterval(() => {
    for (const [subId, chId] of subs) {
      if (channels.get(chId)?.topic === plan.flood.topic) {
        client.unsubscribe(subId);
        subs.delete(subId);
        subs.set(client.subscribe(chId), chId);
        break;
      }
    }
  }, (plan.flood.every_s ?? 0.1) * 1000);
}

let finished = false;
function finish() {
  if (finished) return;
  finished = true;
  out({ event: "summary", counts, stalled, elapsed_s: (Date.now() - t0) / 1000,
        last_time: lastTime });
  if (stalled) {
    ws._socket.destroy();
  } else {
    client.close();
  }
  setTimeout(() => process.exit(0), 100);
}
setTimeout(finish, (plan.duration_s ?? 5) * 1000);
process.on("SIGTERM", finish);   // the summary, now (a benchmark that ends its run)
