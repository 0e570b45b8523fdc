// Print the Khronos glTF validator's JSON report for one .gltf/.glb file (tests call this).
// Usage: node gltf_validate.mjs FILE   (gltf-validator resolved via NODE_PATH)
import { createRequire } from "node:module";
import { readFileSync } from "node:fs";
import path from "node:path";

const require = createRequire(import.meta.url);
const validator = require("gltf-validator");
const file = process.argv[2];
const report = await validator.validateBytes(new Uint8Array(readFileSync(file)), {
  uri: path.basename(file),
  maxIssues: 1000,
  externalResourceFunction: (uri) =>
    Promise.resolve(new Uint8Array(readFileSync(path.join(path.dirname(file), decodeURIComponent(uri))))),
});
process.stdout.write(JSON.stringify(report));
