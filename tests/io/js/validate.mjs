// The Khronos glTF validator on GLB files: prints {file: {errors, warnings, issues: [{code, severity,
// pointer, message}]}} as JSON. usage: node validate.mjs NODE_MODULES FILE.glb ...
import fs from "node:fs";
import path from "node:path";
import { createRequire } from "node:module";

const [modules, ...files] = process.argv.slice(2);
const require = createRequire(path.join(path.resolve(modules), "noop.js"));
const validator = require("gltf-validator");
const out = {};
for (const f of files) {
  const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(f)), { maxIssues: 1000 });
  out[f] = {
    errors: report.issues.numErrors,
    warnings: report.issues.numWarnings,
    // severity: 0 error, 1 warning, 2 info, 3 hint
    issues: report.issues.messages.map((m) => ({ code: m.code, severity: m.severity, pointer: m.pointer ?? "",
                                                 message: m.message })),
  };
}
process.stdout.write(JSON.stringify(out));
