// Validate one .glb/.gltf file with the Khronos glTF validator; print its JSON report.
// usage: node validate.js FILE.glb   (exit 0 when the report could be produced)
const fs = require("fs");
const validator = require("gltf-validator");
const file = process.argv[2];
const data = new Uint8Array(fs.readFileSync(file));
validator
  .validateBytes(data, { maxIssues: 200 })
  .then((report) => console.log(JSON.stringify(report)))
  .catch((err) => {
    console.error(String(err));
    process.exit(1);
  });
