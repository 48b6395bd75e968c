"""An independent Foxglove WebSocket client for the tests: Node.js with the npm packages
``@foxglove/ws-protocol`` (the protocol client), ``@foxglove/rosmsg`` (parses the ``ros2msg``
schema a channel advertises) and ``@foxglove/rosmsg2-serialization`` (decodes the CDR bytes).

:func:`npm_modules` installs them once into ``~/.cache/his_control/npm`` (or
``$HIS_CONTROL_NPM_CACHE``) and skips the test with the reason where node or npm is missing or
the install fails (no network). :func:`run_client` writes the script into the test's tmp folder
and runs it with a JSON plan; it prints one JSON object a line (events), parsed here.

The subprotocol: ``@foxglove/ws-protocol`` 0.8.0's ``FoxgloveClient.SUPPORTED_SUBPROTOCOL`` is
``foxglove.websocket.v1``, which foxglove-sdk 0.30.3's server refuses in the handshake; it
accepts ``foxglove.sdk.v1`` (the same messages under the new name), so the script opens the
WebSocket with that. Node 20 has a WebSocket class behind ``--experimental-websocket`` (22 and
later without the flag).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

PACKAGES = ('@foxglove/ws-protocol@0.8.0', '@foxglove/rosmsg@5.0.5',
            '@foxglove/rosmsg2-serialization@3.1.0')
SUBPROTOCOL = 'foxglove.sdk.v1'

SCRIPT = r"""
const path = require('path');
const nm = process.env.FOXGLOVE_NODE_MODULES;
const { FoxgloveClient } = require(path.join(nm, '@foxglove/ws-protocol'));
const { parse } = require(path.join(nm, '@foxglove/rosmsg'));
const { MessageReader, MessageWriter } = require(path.join(nm, '@foxglove/rosmsg2-serialization'));

const plan = JSON.parse(process.argv[2]);
const out = (obj) => process.stdout.write(JSON.stringify(obj, (k, v) =>
  typeof v === 'bigint' ? v.toString() :
  (ArrayBuffer.isView(v) && !(v instanceof DataView)) ? Array.from(v) : v) + '\n');
const finish = (code) => { out({ event: 'done', code }); process.exit(code); };
setTimeout(() => { out({ event: 'timeout' }); finish(3); }, plan.timeout_ms || 20000);

const ws = new WebSocket(plan.url, plan.subprotocols);
const client = new FoxgloveClient({ ws });
const channels = new Map();     // channel id -> { topic, reader }
const bySub = new Map();        // subscription id -> channel id
const counts = new Map();       // topic -> messages received
const wanted = new Set(plan.subscribe || []);
let advertisedOnce = false;

client.on('error', (e) => {
  out({ event: 'error', error: String(e && e.message || e) });
  if (plan.exit_on_error) finish(1);
});
client.on('close', (e) => { out({ event: 'close', code: e.code, reason: e.reason }); finish(2); });
client.on('open', () => out({ event: 'open', protocol: ws.protocol }));
client.on('serverInfo', (m) => out({ event: 'serverInfo', name: m.name,
  capabilities: m.capabilities, supportedEncodings: m.supportedEncodings }));
let statuses = 0;
client.on('status', (m) => {
  out({ event: 'status', level: m.level, message: m.message });
  statuses += 1;
  if (plan.exit_on_status && statuses >= plan.exit_on_status) finish(0);
});
client.on('parameterValues', (m) => {
  out({ event: 'parameterValues', parameters: m.parameters });
  if (plan.exit_on_parameters) finish(0);
});
client.on('advertise', (list) => {
  for (const ch of list) {
    let reader = null;
    try {
      if (ch.schemaEncoding === 'ros2msg' && ch.encoding === 'cdr') {
        reader = new MessageReader(parse(ch.schema, { ros2: true }));
      }
    } catch (e) { out({ event: 'error', error: 'schema of ' + ch.topic + ': ' + e }); }
    channels.set(ch.id, { topic: ch.topic, reader });
    out({ event: 'advertise', topic: ch.topic, encoding: ch.encoding,
      schemaName: ch.schemaName, schemaEncoding: ch.schemaEncoding, schema: ch.schema });
    if (wanted.has(ch.topic)) {
      bySub.set(client.subscribe(ch.id), ch.id);
      counts.set(ch.topic, 0);
    }
  }
  if (!advertisedOnce) {
    advertisedOnce = true;
    if (plan.get_parameters) client.getParameters(plan.get_parameters, 'req1');
    for (const pub of plan.publish || []) startPublishing(pub);
  }
});
client.on('message', (m) => {
  const chId = bySub.get(m.subscriptionId);
  const ch = channels.get(chId);
  if (!ch) return;
  const n = (counts.get(ch.topic) || 0) + 1;
  counts.set(ch.topic, n);
  const limit = plan.count || 1;
  if (n <= limit) {
    const bytes = new Uint8Array(m.data.buffer, m.data.byteOffset, m.data.byteLength);
    out({ event: 'message', topic: ch.topic, n, timestamp: m.timestamp,
      received_ms: performance.timeOrigin + performance.now(),
      decoded: ch.reader ? ch.reader.readMessage(bytes) : null });
  }
  if (wanted.size && [...wanted].every((t) => (counts.get(t) || 0) >= limit)) finish(0);
});

function startPublishing(pub) {
  const id = client.advertise({ topic: pub.topic, encoding: 'cdr', schemaName: pub.schemaName,
    schemaEncoding: 'ros2msg', schema: pub.schema });
  const writer = new MessageWriter(parse(pub.schema, { ros2: true }));
  const data = writer.writeMessage(pub.message);
  out({ event: 'advertised', topic: pub.topic, bytes: data.byteLength });
  const send = () => { try { client.sendMessage(id, data); } catch (e) {
    out({ event: 'error', error: 'send: ' + e }); } };
  send();
  setInterval(send, pub.period_ms || 100);
}
"""


def npm_modules() -> Path:
    """The node_modules folder with the three packages; pytest.skip with the reason if node
    or npm is missing or the install fails."""
    node, npm = shutil.which('node'), shutil.which('npm')
    if node is None or npm is None:
        pytest.skip(f'node or npm missing (node: {node}, npm: {npm}): the independent '
                    'Foxglove client runs on Node.js')
    cache = Path(os.environ.get('HIS_CONTROL_NPM_CACHE',
                                Path.home() / '.cache' / 'his_control' / 'npm'))
    modules = cache / 'node_modules'
    marker = cache / 'installed.json'
    if marker.is_file() and json.loads(marker.read_text()) == list(PACKAGES) and \
            all((modules / p.rsplit('@', 1)[0]).is_dir() for p in PACKAGES):
        return modules
    cache.mkdir(parents=True, exist_ok=True)
    if not (cache / 'package.json').is_file():
        (cache / 'package.json').write_text('{"name": "his-control-test-client", '
                                            '"private": true}\n')
    try:
        result = subprocess.run([npm, 'install', '--no-audit', '--no-fund', *PACKAGES],
                                cwd=cache, capture_output=True, text=True, timeout=300)
    except subprocess.TimeoutExpired:
        pytest.skip('npm install of the Foxglove client packages timed out (no network?)')
    if result.returncode != 0:
        tail = (result.stderr or result.stdout).strip().splitlines()[-3:]
        pytest.skip('npm install of the Foxglove client packages failed (no network?): ' +
                    ' | '.join(tail))
    marker.write_text(json.dumps(list(PACKAGES)))
    return modules


def node_command(script: Path) -> list[str]:
    """``node`` with the WebSocket class enabled (a flag on Node 20, none from 22)."""
    version = subprocess.run(['node', '--version'], capture_output=True, text=True).stdout
    major = int(version.strip().lstrip('v').split('.')[0] or 0)
    return ['node', *(['--experimental-websocket'] if major < 22 else []), str(script)]


def run_client(tmp: Path, modules: Path, plan: dict[str, Any],
               timeout_s: float = 60.0) -> list[dict[str, Any]]:
    """Run the client with ``plan`` until it ends (all counts in, a status, or its timeout);
    its events in order."""
    script = tmp / 'foxglove_client.js'
    script.write_text(SCRIPT)
    plan = {'subprotocols': [SUBPROTOCOL], **plan}
    result = subprocess.run([*node_command(script), json.dumps(plan)], capture_output=True,
                            text=True, timeout=timeout_s,
                            env=dict(os.environ, FOXGLOVE_NODE_MODULES=str(modules)))
    events = [json.loads(line) for line in result.stdout.splitlines() if line.startswith('{')]
    if result.stderr.strip():
        events.append({'event': 'stderr', 'text': result.stderr.strip()[-2000:]})
    return events


def start_client(tmp: Path, modules: Path, plan: dict[str, Any],
                 name: str = 'client') -> tuple[subprocess.Popen[str], Path]:
    """Start the client in the background (stopped by the caller); its process and the file
    its events go to."""
    script = tmp / 'foxglove_client.js'
    script.write_text(SCRIPT)
    plan = {'subprotocols': [SUBPROTOCOL], **plan}
    out = tmp / f'{name}.jsonl'
    popen = subprocess.Popen([*node_command(script), json.dumps(plan)],
                             stdout=open(out, 'w'),  # noqa: SIM115 (the child holds it)
                             stderr=subprocess.STDOUT, text=True,
                             env=dict(os.environ, FOXGLOVE_NODE_MODULES=str(modules)))
    return popen, out


def read_events(path: Path) -> list[dict[str, Any]]:
    """The events a background client has written so far."""
    out = []
    for line in path.read_text().splitlines():
        if line.startswith('{'):
            try:
                out.append(json.loads(line))
            except ValueError:
                pass            # a line being written
    return out
