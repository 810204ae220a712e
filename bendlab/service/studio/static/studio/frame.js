// Decoders for the studio's binary answers (docs/studio.md), all little-endian.

export class FrameError extends Error {}

function need(buf, bytes, what) {
  if (buf.byteLength < bytes) {
    throw new FrameError(`${what}: ${buf.byteLength} bytes, expected at least ${bytes}`);
  }
}

/**
 * geometry.bin: uint32 nV, uint32 nF, float32[nV*3] positions (mm), uint32[nF*3] faces.
 * hollowed.bin adds uint8[nF] shell ids (0 outer, 1 inner): pass withShells = true.
 * -> {nV, nF, positions: Float32Array, faces: Uint32Array, shells: Uint8Array|null}
 */
export function decodeGeometry(buffer, { withShells = false } = {}) {
  need(buffer, 8, "geometry");
  const dv = new DataView(buffer);
  const nV = dv.getUint32(0, true), nF = dv.getUint32(4, true);
  const posBytes = nV * 12, faceBytes = nF * 12;
  const total = 8 + posBytes + faceBytes + (withShells ? nF : 0);
  need(buffer, total, `geometry with ${nV} vertices, ${nF} faces`);
  // copies: aligned typed arrays whatever the platform's endianness handling (little-endian assumed, as
  // every browser platform is)
  const positions = new Float32Array(buffer.slice(8, 8 + posBytes));
  const faces = new Uint32Array(buffer.slice(8 + posBytes, 8 + posBytes + faceBytes));
  const shells = withShells ? new Uint8Array(buffer.slice(8 + posBytes + faceBytes, total)) : null;
  for (let i = 0; i < faces.length; i++) {
    if (faces[i] >= nV) throw new FrameError(`geometry: face index ${faces[i]} >= ${nV} vertices`);
  }
  return { nV, nF, positions, faces, shells };
}

/**
 * A field answer: uint32 header_len, header JSON (utf-8, space-padded to a multiple of 4), float32[nV]
 * thickness mm, uint8[nV] flags.  nV is checked when given.
 * -> {header, thickness: Float32Array, flags: Uint8Array}
 */
export function decodeField(buffer, nV) {
  need(buffer, 4, "field");
  const dv = new DataView(buffer);
  const headerLen = dv.getUint32(0, true);
  need(buffer, 4 + headerLen, "field header");
  const text = new TextDecoder("utf-8").decode(new Uint8Array(buffer, 4, headerLen));
  let header;
  try { header = JSON.parse(text); } catch (e) { throw new FrameError(`field header is not JSON: ${e.message}`); }
  // the header is padded so that the floats start on a multiple of 4; tolerate a server that did not pad
  const start = 4 + headerLen;
  const rest = buffer.byteLength - start;
  const count = nV !== undefined ? nV : Math.floor(rest / 5);
  if (rest !== count * 5) {
    throw new FrameError(`field: ${rest} bytes after the header, expected ${count * 5} for ${count} vertices`);
  }
  const thickness = new Float32Array(buffer.slice(start, start + 4 * count));
  const flags = new Uint8Array(buffer, start + 4 * count, count);
  return { header, thickness, flags };
}

export const FLAG_TOO_SOFT = 1, FLAG_TOO_STIFF = 2, FLAG_EXTRAPOLATES = 4;
