// The parasight.v1 protocol in the browser: the schema is the daemon's own proto/parasight.proto,
// fetched from the daemon and parsed by protobufjs, so the page and the daemon cannot drift apart.
// One Envelope per binary WebSocket message (the daemon's web gateway does the stream framing).
import * as protobuf from "protobufjs";

export const PROTOCOL_MAJOR = 1;
export const PROTOCOL_MINOR = 2;

export type Long = { toNumber(): number; toString(): string } | number;
export function num(v: Long | null | undefined): number {
  if (v === null || v === undefined) return 0;
  return typeof v === "number" ? v : v.toNumber();
}
export function key(v: Long): string {
  return typeof v === "number" ? String(v) : v.toString();
}

export interface Envelope {
  hello?: object;
  welcome?: { serverName?: string; sessionId?: string; sourceUri?: string };
  framePose?: any;
  trackBatch?: any;
  mapDelta?: any;
  mapSnapshot?: any;
  stats?: any;
  preview?: any;
  event?: any;
  error?: { code?: number; message?: string; requestId?: Long };
  controlReply?: any;
}

export class Protocol {
  private envelope: protobuf.Type;
  readonly root: protobuf.Root;

  private constructor(root: protobuf.Root) {
    this.root = root;
    this.envelope = root.lookupType("parasight.v1.Envelope");
  }

  static async load(url = "parasight.proto"): Promise<Protocol> {
    const response = await fetch(url);
    if (!response.ok) throw new Error(`cannot fetch ${url}: HTTP ${response.status}`);
    const parsed = protobuf.parse(await response.text());
    return new Protocol(parsed.root);
  }

  enumValue(enumName: string, value: string): number {
    const e = this.root.lookupEnum("parasight.v1." + enumName);
    const v = e.values[value];
    if (v === undefined) throw new Error(`no ${value} in ${enumName}`);
    return v;
  }

  enumName(enumName: string, value: number): string {
    const e = this.root.lookupEnum("parasight.v1." + enumName);
    return e.valuesById[value] ?? String(value);
  }

  encode(message: Envelope): Uint8Array {
    const error = this.envelope.verify(message);
    if (error) throw new Error("bad envelope: " + error);
    return this.envelope.encode(this.envelope.create(message)).finish();
  }

  decode(bytes: ArrayBuffer): Envelope {
    return this.envelope.decode(new Uint8Array(bytes)) as unknown as Envelope;
  }
}
