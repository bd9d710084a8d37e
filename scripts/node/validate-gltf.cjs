// Validates every .glb under the folders given (Khronos glTF-Validator, npm
// gltf-validator); prints one JSON line per file and exits 1 on any error.
// Used by tests/publish (NODE_PATH=.venv/node/node_modules).
const fs = require("fs");
const path = require("path");
const validator = require("gltf-validator");

function glbs(dir) {
  return fs.readdirSync(dir, { withFileTypes: true }).flatMap((e) => {
    const p = path.join(dir, e.name);
    return e.isDirectory() ? glbs(p) : p.endsWith(".glb") ? [p] : [];
  });
}

(async () => {
  let bad = 0;
  for (const file of process.argv.slice(2).flatMap(glbs)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
      uri: file,
      maxIssues: 50,
    });
    const n = report.issues;
    if (n.numErrors > 0) bad++;
    console.log(
      JSON.stringify({
        file,
        errors: n.numErrors,
        warnings: n.numWarnings,
        messages: n.messages.filter((m) => m.severity === 0).map((m) => `${m.code}: ${m.message}`),
      }),
    );
  }
  process.exit(bad ? 1 : 0);
})();
