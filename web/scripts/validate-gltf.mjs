// Validate glTF/GLB files with the Khronos glTF validator.
//
// Usage: node web/scripts/validate-gltf.mjs [FILE ...]
//   With no FILE arguments, reads newline-separated paths from standard input.
// Prints one JSON object on stdout:
//   {"validator": "<version>", "files": {"<path>": {"errors": n, "warnings": n, "infos": n,
//     "hints": n, "messages": [{"code", "message", "severity", "pointer"?, "offset"?}], "error"?: "..."}}}
// Exit code: 0 when every file has 0 errors and 0 warnings, 1 otherwise, 2 on bad usage.
import { readFile } from "node:fs/promises";
import path from "node:path";
import validator from "gltf-validator";

const SEVERITY = ["error", "warning", "info", "hint"];

async function readStdin() {
  const chunks = [];
  for await (const chunk of process.stdin) chunks.push(chunk);
  return Buffer.concat(chunks).toString("utf8");
}

async function validateFile(file) {
  let bytes;
  try {
    bytes = await readFile(file);
  } catch (err) {
    return { errors: 1, warnings: 0, infos: 0, hints: 0, messages: [], error: `cannot read: ${err.message}` };
  }
  try {
    const report = await validator.validateBytes(new Uint8Array(bytes), {
      uri: path.basename(file),
      maxIssues: 0,
      writeTimestamp: false,
      externalResourceFunction: async (uri) =>
        new Uint8Array(await readFile(path.resolve(path.dirname(file), decodeURIComponent(uri)))),
    });
    const issues = report.issues;
    return {
      errors: issues.numErrors,
      warnings: issues.numWarnings,
      infos: issues.numInfos,
      hints: issues.numHints,
      messages: issues.messages.map((m) => ({ ...m, severity: SEVERITY[m.severity] ?? m.severity })),
    };
  } catch (err) {
    return { errors: 1, warnings: 0, infos: 0, hints: 0, messages: [], error: String(err) };
  }
}

const args = process.argv.slice(2);
const files = args.length > 0 ? args : (await readStdin()).split(/\r?\n/).filter((line) => line.length > 0);
if (files.length === 0) {
  process.stderr.write("usage: node validate-gltf.mjs FILE... (or paths on stdin)\n");
  process.exit(2);
}
const result = { validator: validator.version(), files: {} };
let clean = true;
for (const file of files) {
  const report = await validateFile(file);
  result.files[file] = report;
  if (report.errors > 0 || report.warnings > 0) clean = false;
}
process.stdout.write(JSON.stringify(result) + "\n");
process.exit(clean ? 0 : 1);
