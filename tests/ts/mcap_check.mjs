// Read MCAP files with Foxglove's TypeScript reader (@mcap/core) the way Foxglove does: indexed reader,
// chunk CRCs validated, every message decoded with its channel's schema (JSON / protobuf via
// @mcap/support), then a stream read of every record to the footer. Prints one JSON object to stdout.
// Usage: node mcap_check.mjs FILE...   (run from a directory where @mcap/core, @mcap/nodejs and
// @mcap/support are installed)
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers, protobufFromBinaryDescriptor } from "@mcap/support";
import { open, readFile } from "node:fs/promises";

const decompressHandlers = await loadDecompressHandlers();
const text = new TextDecoder();
const results = {};
for (const path of process.argv.slice(2)) {
  const out = { errors: [] };
  const fh = await open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({ readable: new FileHandleReadable(fh), decompressHandlers });
    out.profile = reader.header.profile;
    out.chunks = reader.chunkIndexes.length;
    const topicOf = (id) => reader.channelsById.get(id)?.topic ?? `#${id}`;
    out.statistics = reader.statistics
      ? {
          messageCount: Number(reader.statistics.messageCount),
          channelCount: reader.statistics.channelCount,
          schemaCount: reader.statistics.schemaCount,
          counts: Object.fromEntries([...reader.statistics.channelMessageCounts].map(([k, v]) => [topicOf(k), Number(v)])),
        }
      : null;
    out.dataSectionCrc = reader.dataSectionCrc ?? null;
    const decoders = new Map();
    out.schemas = {};
    for (const [id, ch] of reader.channelsById) {
      const schema = reader.schemasById.get(ch.schemaId);
      if (!schema) {
        out.errors.push(`channel ${ch.topic}: no schema (schema id ${ch.schemaId})`);
        continue;
      }
      out.schemas[ch.topic] = { name: schema.name, encoding: schema.encoding, messageEncoding: ch.messageEncoding };
      try {
        if (ch.messageEncoding === "json" && schema.encoding === "jsonschema") {
          JSON.parse(text.decode(schema.data));
          decoders.set(id, (d) => JSON.parse(text.decode(d)));
        } else if (ch.messageEncoding === "protobuf" && schema.encoding === "protobuf") {
          const type = protobufFromBinaryDescriptor(schema.data).lookupType(schema.name);
          decoders.set(id, (d) => type.decode(d));
        } else {
          out.errors.push(`channel ${ch.topic}: unexpected encodings ${ch.messageEncoding}/${schema.encoding}`);
        }
      } catch (e) {
        out.errors.push(`channel ${ch.topic}: schema ${schema.name} unusable: ${e.message}`);
      }
    }
    const counts = {};
    let n = 0;
    let last = -1n;
    for await (const msg of reader.readMessages({ validateCrcs: true })) {
      const topic = topicOf(msg.channelId);
      counts[topic] = (counts[topic] ?? 0) + 1;
      try {
        decoders.get(msg.channelId)?.(msg.data);
      } catch (e) {
        if (out.errors.length < 20) out.errors.push(`${topic}: message does not decode: ${e.message}`);
      }
      if (msg.logTime < last) out.errors.push(`${topic}: messages out of log-time order`);
      last = msg.logTime;
      n++;
    }
    out.messages = n;
    out.counts = counts;
    out.metadata = [];
    for await (const m of reader.readMetadata()) out.metadata.push(m.name);
    out.attachments = [];
    for await (const a of reader.readAttachments({ validateCrcs: true })) out.attachments.push(a.name);
    const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
    stream.append(await readFile(path));
    let records = 0;
    let footer = false;
    let dataEndCrc = null;
    for (let r; (r = stream.nextRecord()); ) {
      records++;
      if (r.type === "Footer") footer = true;
      if (r.type === "DataEnd") dataEndCrc = r.dataSectionCrc;
    }
    out.stream = { records, footer, done: stream.done(), dataEndCrc };
  } catch (e) {
    out.errors.push(`${e.name}: ${e.message}`);
  } finally {
    await fh.close();
  }
  results[path] = out;
}
process.stdout.write(JSON.stringify(results));
