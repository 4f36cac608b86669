// Read an MCAP file with the TypeScript reference implementation (@mcap/core) and print
// what is in it as one JSON document on stdout, for tests/test_export.py to compare with
// what the Python side wrote.
//
//   node read_mcap.mjs FILE.mcap [N_FIRST]
//
// Output: library, profile, chunk compressions and count, statistics (message counts per
// topic from the summary), per topic (channel) the schema name and encoding, message
// encoding, the messages counted while reading them all through the chunk indexes, the
// first and last log_time, and the first N_FIRST (default 3) messages decoded from JSON
// (with t0_ns also as its exact text: JSON.parse reads integers as doubles);
// every Metadata record by name, as read through the metadata index.
// Times are ns as decimal strings (BigInt has no JSON form).

import { open } from "node:fs/promises";

import zstd from "@foxglove/wasm-zstd";
import { McapIndexedReader } from "@mcap/core";

const [path, nFirstArg] = process.argv.slice(2);
const nFirst = Number(nFirstArg ?? 3);

await zstd.isLoaded;
const handle = await open(path, "r");
const size = BigInt((await handle.stat()).size);
const readable = {
  size: async () => size,
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    const { bytesRead } = await handle.read(buf, 0, Number(length), Number(offset));
    if (bytesRead !== Number(length)) throw new Error(`short read at ${offset}`);
    return buf;
  },
};

const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: {
    zstd: (data, decompressedSize) => zstd.decompress(data, Number(decompressedSize)),
  },
});

const decoder = new TextDecoder();
const topics = {};
for (const channel of reader.channelsById.values()) {
  const schema = reader.schemasById.get(channel.schemaId);
  topics[channel.topic] = {
    schema: schema?.name ?? null,
    schemaEncoding: schema?.encoding ?? null,
    schemaTitle: schema ? JSON.parse(decoder.decode(schema.data)).title ?? null : null,
    messageEncoding: channel.messageEncoding,
    count: 0,
    statsCount: Number(reader.statistics?.channelMessageCounts.get(channel.id) ?? -1),
    firstLogTime: null,
    lastLogTime: null,
    first: [],
    ordered: true,
  };
}

const byId = new Map([...reader.channelsById.values()].map((c) => [c.id, topics[c.topic]]));
for await (const msg of reader.readMessages()) {
  const t = byId.get(msg.channelId);
  if (t.lastLogTime !== null && msg.logTime < BigInt(t.lastLogTime)) t.ordered = false;
  t.count += 1;
  if (t.firstLogTime === null) t.firstLogTime = msg.logTime.toString();
  t.lastLogTime = msg.logTime.toString();
  if (t.first.length < nFirst) {
    const text = decoder.decode(msg.data);
    // JSON.parse reads integers as doubles: t0_ns (about 1.8e18) is also given as its text
    const t0 = /"t0_ns":(-?\d+)/.exec(text);
    t.first.push({ logTime: msg.logTime.toString(), publishTime: msg.publishTime.toString(),
                   t0NsText: t0 ? t0[1] : null, data: JSON.parse(text) });
  }
}

const metadata = {};
for await (const record of reader.readMetadata()) {
  metadata[record.name] = Object.fromEntries(record.metadata);
}

await handle.close();
process.stdout.write(JSON.stringify({
  library: reader.header.library,
  profile: reader.header.profile,
  chunkCount: reader.chunkIndexes.length,
  compressions: [...new Set(reader.chunkIndexes.map((c) => c.compression))],
  messageCount: Number(reader.statistics?.messageCount ?? -1),
  messageStartTime: reader.statistics?.messageStartTime.toString() ?? null,
  messageEndTime: reader.statistics?.messageEndTime.toString() ?? null,
  metadataIndexNames: reader.metadataIndexes.map((m) => m.name),
  topics,
  metadata,
}));
