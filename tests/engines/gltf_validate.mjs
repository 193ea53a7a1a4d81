// gltf-validator (the Khronos validator, compiled to JS) on a .gltf file: prints its report.
import validator from "gltf-validator";
import fs from "fs";
const path = process.argv[2];
const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(path)), { uri: path });
console.log(JSON.stringify({ issues: report.issues, validatorVersion: report.validatorVersion }));
