// Independent MCAP reader for tailright logs: the TypeScript @mcap/core (Foxglove's reader, what
// Foxglove Studio itself uses), not the Python `mcap` package the logger writes with.
//
// usage: node read_mcap.mjs FILE.mcap MODULES_DIR
//   MODULES_DIR: the directory holding node_modules/@mcap/{core,support} and @foxglove/schemas
//   (npm install --prefix).
// Prints one JSON object: what a streaming read found (every record up to a cut, for a crashed
// log), what the indexed read found (summary, statistics, message index; complete files only),
// every message that does not match its channel's JSON schema, each foxglove.* schema compared by
// name and field with Foxglove's own (@foxglove/schemas), the offsets log_time - t_ns, and the
// transform chain tail_end -> ... -> world resolved from /tf at a few instants.
import { readFile, open } from "node:fs/promises";
import { createRequire } from "node:module";
import { join } from "node:path";

const [file, modulesDir] = process.argv.slice(2);
if (!file || !modulesDir) {
  console.error("usage: node read_mcap.mjs FILE.mcap MODULES_DIR");
  process.exit(2);
}
const require = createRequire(join(modulesDir, "node_modules", "resolver.cjs"));
const { McapStreamReader, McapIndexedReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");
const foxgloveSchemas = require("@foxglove/schemas/jsonschema");

const MAX_PROBLEMS = 20;
const decoder = new TextDecoder();

// A small JSON-schema check covering what tailright schemas use: object/required/properties,
// type (one or a list), enum, array items with minItems/maxItems.
function typeOk(value, type) {
  switch (type) {
    case "integer": return Number.isInteger(value);
    case "number": return typeof value === "number";
    case "null": return value === null;
    case "string": return typeof value === "string";
    case "array": return Array.isArray(value);
    case "object": return value !== null && typeof value === "object" && !Array.isArray(value);
    case "boolean": return typeof value === "boolean";
    default: return false;
  }
}

function check(schema, value, where, problems) {
  if (problems.length >= MAX_PROBLEMS) return;
  if (schema.type !== undefined) {
    const types = Array.isArray(schema.type) ? schema.type : [schema.type];
    if (!types.some((t) => typeOk(value, t))) {
      problems.push(`${where}: ${JSON.stringify(value)} is not ${types.join("|")}`);
      return;
    }
  }
  if (schema.enum !== undefined && !schema.enum.includes(value)) {
    problems.push(`${where}: ${JSON.stringify(value)} not in enum ${JSON.stringify(schema.enum)}`);
  }
  if (Array.isArray(value)) {
    if (schema.minItems !== undefined && value.length < schema.minItems) problems.push(`${where}: ${value.length} < minItems ${schema.minItems}`);
    if (schema.maxItems !== undefined && value.length > schema.maxItems) problems.push(`${where}: ${value.length} > maxItems ${schema.maxItems}`);
    if (schema.items) value.forEach((v, i) => check(schema.items, v, `${where}[${i}]`, problems));
  } else if (typeOk(value, "object")) {
    for (const key of schema.required ?? []) {
      if (!(key in value)) problems.push(`${where}: required field ${key} missing`);
    }
    for (const [key, sub] of Object.entries(schema.properties ?? {})) {
      if (key in value) check(sub, value[key], `${where}.${key}`, problems);
    }
    if (schema.properties) {
      for (const key of Object.keys(value)) {
        if (!(key in schema.properties)) problems.push(`${where}: field ${key} not in the schema`);
      }
    }
  }
}

// A schema's shape by name and field: titles, types, fields, items, required, enum constants.
function shape(schema) {
  if (schema === undefined || schema === null) return null;
  const out = {};
  if (schema.title !== undefined) out.title = schema.title;
  if (schema.type !== undefined) out.type = schema.type;
  if (schema.properties) out.properties = Object.fromEntries(Object.entries(schema.properties).map(([k, v]) => [k, shape(v)]));
  if (schema.items) out.items = shape(schema.items);
  if (schema.required) out.required = [...schema.required].sort();
  if (schema.oneOf) out.oneOf = schema.oneOf.map((o) => [o.title, o.const]);
  if (schema.minimum !== undefined) out.minimum = schema.minimum;
  if (schema.maximum !== undefined) out.maximum = schema.maximum;
  return out;
}

function foxgloveCheck(schemas) {
  const out = {};
  for (const [name, s] of Object.entries(schemas)) {
    if (!name.startsWith("foxglove.")) continue;
    const official = foxgloveSchemas[name.slice("foxglove.".length)];
    out[name] = { known: official !== undefined,
                  equal: official !== undefined && JSON.stringify(shape(s.schema)) === JSON.stringify(shape(official)),
                  ours: shape(s.schema), official: shape(official) };
  }
  return out;
}

// Quaternion and vector helpers for walking a transform chain.
function qmul(a, b) {
  return { x: a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y, y: a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
           z: a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w, w: a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z };
}
function rotate(q, v) {
  const r = qmul(qmul(q, { x: v.x, y: v.y, z: v.z, w: 0 }), { x: -q.x, y: -q.y, z: -q.z, w: q.w });
  return { x: r.x, y: r.y, z: r.z };
}

// The pose of `frame` in `root` at time t (ns), from the latest transform of each child at or before t.
function resolve(history, frame, root, t) {
  let pos = { x: 0, y: 0, z: 0 };
  let rot = { x: 0, y: 0, z: 0, w: 1 };
  const chain = [frame];
  for (let f = frame, hops = 0; f !== root; hops++) {
    const list = history.get(f);
    const tf = list && [...list].reverse().find((e) => e.t <= t);
    if (!tf || hops > 16) return { chain, resolved: false };
    // child point p -> parent: R p + T; compose onto what was accumulated below.
    const q = tf.tf.rotation;
    const tr = tf.tf.translation;
    const p = rotate(q, pos);
    pos = { x: p.x + tr.x, y: p.y + tr.y, z: p.z + tr.z };
    rot = qmul(q, rot);
    f = tf.tf.parent_frame_id;
    chain.push(f);
  }
  return { chain, resolved: true, position: pos, rotation: rot };
}

function streamRead(bytes, decompressHandlers) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(bytes);
  const out = { header: null, schemas: {}, channels: {}, counts: {}, metadata: {}, footer: false,
                dataEnd: false, error: null, problems: [], offsets: {}, firstLogTime: null, tf: [] };
  const tfHistory = new Map();
  const schemaById = new Map();
  const channelById = new Map();
  try {
    for (let rec; (rec = reader.nextRecord()); ) {
      switch (rec.type) {
        case "Header":
          out.header = { profile: rec.profile, library: rec.library };
          break;
        case "Schema": {
          const parsed = rec.encoding === "jsonschema" ? JSON.parse(decoder.decode(rec.data)) : null;
          schemaById.set(rec.id, { name: rec.name, encoding: rec.encoding, schema: parsed });
          out.schemas[rec.name] = { id: rec.id, encoding: rec.encoding, schema: parsed };
          break;
        }
        case "Channel": {
          const schema = schemaById.get(rec.schemaId);
          channelById.set(rec.id, { topic: rec.topic, schema });
          out.channels[rec.topic] = { id: rec.id, schemaName: schema ? schema.name : null,
                                      messageEncoding: rec.messageEncoding };
          out.counts[rec.topic] ??= 0;
          break;
        }
        case "Message": {
          const ch = channelById.get(rec.channelId);
          if (!ch) {
            out.problems.push(`message on unknown channel ${rec.channelId}`);
            break;
          }
          out.counts[ch.topic] += 1;
          const msg = JSON.parse(decoder.decode(rec.data));
          if (ch.schema && ch.schema.schema && out.problems.length < MAX_PROBLEMS) {
            check(ch.schema.schema, msg, `${ch.topic}#${out.counts[ch.topic]}`, out.problems);
          }
          if (typeof msg.t_ns === "number") {
            const off = String(rec.logTime - BigInt(msg.t_ns));
            out.offsets[off] = (out.offsets[off] ?? 0) + 1;
          }
          if (out.firstLogTime === null) out.firstLogTime = String(rec.logTime);
          if (ch.topic === "/tf") {
            for (const tf of msg.transforms) {
              const t = BigInt(tf.timestamp.sec) * 1000000000n + BigInt(tf.timestamp.nsec);
              if (!tfHistory.has(tf.child_frame_id)) tfHistory.set(tf.child_frame_id, []);
              tfHistory.get(tf.child_frame_id).push({ t, tf });
            }
            // every 25th /tf message: where the tail end is in the world then
            if (tfHistory.get("body") && (tfHistory.get("body").length % 25 === 1)) {
              out.tf.push({ t: String(rec.logTime), ...resolve(tfHistory, "tail_end", "world", rec.logTime) });
            }
          }
          break;
        }
        case "Metadata":
          out.metadata[rec.name] = Object.fromEntries(rec.metadata);
          break;
        case "DataEnd":
          out.dataEnd = true;
          break;
        case "Footer":
          out.footer = true;
          break;
        default:
          break;
      }
    }
  } catch (err) {
    out.error = `${err.name}: ${err.message}`;
  }
  if (!out.footer && !out.error) out.error = `stream ended without a footer (${reader.bytesRemaining()} bytes left unparsed)`;
  out.foxglove = foxgloveCheck(out.schemas);
  return out;
}

async function indexedRead(path, decompressHandlers) {
  const handle = await open(path, "r");
  try {
    const size = BigInt((await handle.stat()).size);
    const readable = {
      size: async () => size,
      read: async (offset, length) => {
        const buf = new Uint8Array(Number(length));
        await handle.read(buf, 0, Number(length), Number(offset));
        return buf;
      },
    };
    const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
    const topicById = new Map([...reader.channelsById].map(([id, ch]) => [id, ch.topic]));
    const counts = Object.fromEntries([...topicById.values()].map((t) => [t, 0]));
    let last = -1n;
    let outOfOrder = 0;
    for await (const msg of reader.readMessages()) {
      counts[topicById.get(msg.channelId)] += 1;
      if (msg.logTime < last) outOfOrder += 1;
      last = msg.logTime;
    }
    const stats = reader.statistics;
    const statCounts = {};
    if (stats) {
      for (const [id, n] of stats.channelMessageCounts) statCounts[topicById.get(id)] = Number(n);
    }
    const metadata = {};
    for await (const m of reader.readMetadata()) metadata[m.name] = Object.fromEntries(m.metadata);
    return {
      error: null, counts, outOfOrder, metadata,
      statistics: stats ? { messageCount: Number(stats.messageCount), schemaCount: stats.schemaCount,
                            channelCount: stats.channelCount, channelMessageCounts: statCounts } : null,
      schemas: Object.fromEntries([...reader.schemasById.values()].map((s) => [s.name, s.encoding])),
      chunks: reader.chunkIndexes.length,
    };
  } catch (err) {
    return { error: `${err.name}: ${err.message}` };
  } finally {
    await handle.close();
  }
}

const decompressHandlers = await loadDecompressHandlers();
const bytes = new Uint8Array(await readFile(file));
const result = { file, stream: streamRead(bytes, decompressHandlers), indexed: await indexedRead(file, decompressHandlers) };
process.stdout.write(JSON.stringify(result) + "\n");
