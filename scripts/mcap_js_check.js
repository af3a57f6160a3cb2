// Reads recordings with @mcap/core's indexed reader, the TypeScript MCAP library Foxglove's app
// opens files with, decompressing zstd with @mcap/support; prints, per file, the messages per topic,
// the schemas, the chunks, and how many JSON messages failed to parse.
//
//   mkdir /tmp/mcapjs && cd /tmp/mcapjs && npm install @mcap/core @mcap/nodejs @mcap/support
//   NODE_PATH=/tmp/mcapjs/node_modules node scripts/mcap_js_check.js flight.mcap day/day-0000.mcap
const { McapIndexedReader } = require("@mcap/core");
const { FileHandleReadable } = require("@mcap/nodejs");
const { loadDecompressHandlers } = require("@mcap/support");
const fs = require("fs/promises");
(async () => {
  const decompressHandlers = await loadDecompressHandlers();
  for (const path of process.argv.slice(2)) {
    const fh = await fs.open(path, "r");
    const reader = await McapIndexedReader.Initialize({ readable: new FileHandleReadable(fh), decompressHandlers });
    const counts = {}; let bad = 0; const decoder = new TextDecoder();
    for await (const m of reader.readMessages()) {
      const ch = reader.channelsById.get(m.channelId);
      counts[ch.topic] = (counts[ch.topic] || 0) + 1;
      if (ch.messageEncoding === "json") { try { JSON.parse(decoder.decode(m.data)); } catch (e) { bad++; } }
    }
    const schemas = [...reader.schemasById.values()].map((s) => s.name).sort();
    console.log(JSON.stringify({ path, messages: Object.values(counts).reduce((a, b) => a + b, 0), bad_json: bad,
                                 chunks: reader.chunkIndexes.length, counts, schemas }));
    await fh.close();
  }
})().catch((e) => { console.error(String(e)); process.exit(1); });
