// Read MCAP files with @mcap/core, the TypeScript reader of Foxglove and Lichtblick, and print
// what it saw as one JSON line per file: the whole file in log-time order, every topic read by
// itself, and seeks by time and by topic + time (tests/test_mcap_js.py compares it with the
// Python mcap reader). A file it refuses prints {"path", "error"}.
//
// usage: node read_mcap.mjs FILE... (zstd and lz4 chunks: fzstd; uncompressed: as stored)
import { createHash } from "node:crypto";
import { open } from "node:fs/promises";

import { McapIndexedReader } from "@mcap/core";
import { decompress } from "fzstd";

const decompressHandlers = {
  zstd: (data, size) => {
    const out = decompress(data);
    if (BigInt(out.byteLength) !== size) throw new Error(`zstd chunk: ${out.byteLength} bytes, expected ${size}`);
    return out;
  },
};

async function readable(path) {
  const handle = await open(path, "r");
  const { size } = await handle.stat();
  return {
    handle,
    size: async () => BigInt(size),
    read: async (offset, length) => {
      const buffer = new Uint8Array(Number(length));
      const { bytesRead } = await handle.read(buffer, 0, buffer.length, Number(offset));
      if (bytesRead !== buffer.length) throw new Error(`short read at ${offset}`);
      return buffer;
    },
  };
}

async function collect(reader, args) {
  const out = [];
  for await (const m of reader.readMessages({ validateCrcs: true, ...args })) {
    out.push({ topic: reader.channelsById.get(m.channelId).topic, logTime: m.logTime, sequence: m.sequence,
               data: m.data });
  }
  return out;
}

function digest(messages) {
  // per topic: count, and sha256 of the data in (logTime, sequence) order
  const byTopic = {};
  for (const m of messages) (byTopic[m.topic] ??= []).push(m);
  const out = {};
  for (const [topic, list] of Object.entries(byTopic)) {
    list.sort((a, b) => (a.logTime < b.logTime ? -1 : a.logTime > b.logTime ? 1 : a.sequence - b.sequence));
    const hash = createHash("sha256");
    for (const m of list) hash.update(m.data);
    out[topic] = { count: list.length, sha256: hash.digest("hex") };
  }
  return out;
}

async function report(path) {
  const r = await readable(path);
  try {
    const reader = await McapIndexedReader.Initialize({ readable: r, decompressHandlers });
    const all = await collect(reader, {});
    const ordered = all.every((m, i) => i === 0 || all[i - 1].logTime <= m.logTime);
    const topics = [...new Set([...reader.channelsById.values()].map((c) => c.topic))].sort();
    const single = {};
    for (const topic of topics) single[topic] = digest(await collect(reader, { topics: [topic] }))[topic] ?? null;
    const stats = reader.statistics;
    const start = stats.messageStartTime, end = stats.messageEndTime;
    const mid = start + (end - start) / 2n;
    const after = await collect(reader, { startTime: mid });
    const busiest = topics.reduce((a, t) => ((single[t]?.count ?? 0) > (single[a]?.count ?? 0) ? t : a), topics[0]);
    const window = await collect(reader, { topics: [busiest], startTime: mid, endTime: mid + 1_000_000_000n });
    return {
      path, chunks: reader.chunkIndexes.length,
      chunksWithMessageIndexes: reader.chunkIndexes.filter((c) => c.messageIndexOffsets.size > 0).length,
      messageCount: Number(stats.messageCount), ordered, whole: digest(all), single,
      seek: { startTime: mid.toString(), count: after.length, allAfter: after.every((m) => m.logTime >= mid) },
      seekTopic: { topic: busiest, startTime: mid.toString(), endTime: (mid + 1_000_000_000n).toString(),
                   count: window.length,
                   inside: window.every((m) => m.topic === busiest && m.logTime >= mid
                                         && m.logTime <= mid + 1_000_000_000n) },
    };
  } catch (error) {
    return { path, error: String(error?.message ?? error) };
  } finally {
    await r.handle.close();
  }
}

for (const path of process.argv.slice(2)) console.log(JSON.stringify(await report(path)));
