// The board's page: cards of what the service recognizes, fed by the board's WebSocket.
// Every name and label is written as text (textContent), never as markup.

const params = new URLSearchParams(location.search);
const token = params.get("token");
const withToken = (path) => (token ? `${path}${path.includes("?") ? "&" : "?"}token=${encodeURIComponent(token)}` : path);

const cards = new Map(); // performer -> card
let bones = [];
let clockOffset = 0; // the board's clock (s) less this page's
const boardNow = () => performance.now() / 1000 + clockOffset;
const grid = document.getElementById("cards");
const template = document.getElementById("card");

function colour(label) {
  if (!label || label === "unknown") return "#555b66";
  if (label === "lost") return "#2a2f36";
  let h = 0;
  for (const ch of label) h = (h * 31 + ch.codePointAt(0)) % 360;
  return `hsl(${h}, 60%, 55%)`;
}

function percent(x) {
  return `${Math.round(x * 100)}%`;
}

function makeCard(performer) {
  const el = template.content.firstElementChild.cloneNode(true);
  el.dataset.performer = performer;
  el.querySelector(".name").textContent = performer;
  const card = { el, performer, data: null, pose: null, clip: null, clipStart: 0 };
  el.addEventListener("click", (e) => {
    if (e.target.closest(".nearest") || e.target.closest("a")) return;
    el.classList.toggle("open");
  });
  grid.appendChild(el);
  cards.set(performer, card);
  if (cards.size === 1) el.classList.add("open"); // one performer: shown large
  return card;
}

function showCard(data) {
  const card = cards.get(data.performer) || makeCard(data.performer);
  card.data = data;
  const el = card.el;
  el.classList.toggle("lost", data.state !== "active");
  el.querySelector(".state").textContent = data.state;
  el.querySelector(".rule-label").textContent = data.rule;
  el.querySelector(".rule-confidence").textContent = percent(data.rule_confidence);
  el.querySelector(".library-label").textContent = data.library ?? "—";
  el.querySelector(".library-confidence").textContent = data.library === null ? "" : percent(data.library_confidence);
  showNearest(card);
  const h = data.health;
  el.querySelector(".health").textContent = h
    ? `${h.fps.toFixed(0)} fps in · ${h.dropped} dropped · ${h.queued} queued · ${h.refused} refused · worker ${h.worker}`
    : "";
  drawTimeline(card);
}

function showNearest(card) {
  const list = card.el.querySelector(".nearest");
  list.replaceChildren();
  for (const m of card.data.nearest) {
    const li = document.createElement("li");
    li.classList.toggle("playing", card.clip !== null && card.clip.clip === m.clip);
    const play = document.createElement("button");
    play.textContent = `${m.clip} · ${m.label}`;
    play.title = "play this clip beside the live figure";
    play.addEventListener("click", () => playClip(card, m.clip));
    const dist = document.createElement("span");
    dist.className = "dist";
    dist.textContent = m.distance.toFixed(3);
    const source = document.createElement("a");
    source.href = withToken(`source?id=${encodeURIComponent(m.clip)}`);
    source.textContent = "source";
    source.setAttribute("download", "");
    li.append(play, dist, source);
    list.appendChild(li);
  }
}

async function playClip(card, id) {
  const caption = card.el.querySelector(".clip-name");
  caption.textContent = `loading ${id}`;
  card.el.classList.add("open");
  const response = await fetch(withToken(`clip?id=${encodeURIComponent(id)}`));
  if (!response.ok) {
    caption.textContent = `${id}: ${await response.text()}`;
    return;
  }
  card.clip = await response.json();
  card.clipStart = performance.now();
  caption.textContent = `${card.clip.clip} · ${card.clip.label}`;
  card.el.querySelector(".clip").dataset.playing = card.clip.clip;
  showNearest(card);
}

function drawTimeline(card) {
  const canvas = card.el.querySelector(".timeline");
  const g = canvas.getContext("2d");
  const { width, height } = canvas;
  g.clearRect(0, 0, width, height);
  const data = card.data;
  const span = 60;
  const now = boardNow();
  const x = (t) => ((t - (now - span)) / span) * width;
  let changes = 0;
  for (const [row, strip] of [[0, "rules"], [1, "library"]]) {
    const marks = data.timeline.filter((m) => m[1] === strip);
    for (let i = 0; i < marks.length; i++) {
      const [t, , label] = marks[i];
      const end = i + 1 < marks.length ? marks[i + 1][0] : now;
      const left = Math.max(0, x(t));
      const w = Math.max(1, x(end) - left);
      g.fillStyle = colour(label);
      g.fillRect(left, row * (height / 2) + 1, w, height / 2 - 2);
      if (w > 8 * label.length) {
        g.fillStyle = "#0c0f13"; // the label on its own stretch, where it fits
        g.font = "12px system-ui, sans-serif";
        g.fillText(label, left + 3, row * (height / 2) + height / 2 - 5);
      }
      if (i > 0) {
        g.fillStyle = "#fff";
        g.fillRect(x(t), row * (height / 2), 1, height / 2); // the moment the label changed
      }
      changes += 1;
    }
  }
  canvas.dataset.changes = String(changes);
}

// a pose as the board sends it: its 48 float32 (x, y, z of the 16 joints) in base64
function decodePose(text) {
  const bytes = Uint8Array.from(atob(text), (c) => c.charCodeAt(0));
  const f = new Float32Array(bytes.buffer);
  return Array.from({ length: f.length / 3 }, (_, i) => [f[3 * i], f[3 * i + 1], f[3 * i + 2]]);
}

function drawFigure(canvas, joints, highlight) {
  const g = canvas.getContext("2d");
  const { width, height } = canvas;
  g.clearRect(0, 0, width, height);
  if (!joints) return;
  const a = 0.45; // a three-quarter view: the legs' swing reads as depth
  const scale = height / 2.1;
  const px = (p) => width / 2 + (p[0] * Math.cos(a) + p[2] * Math.sin(a)) * scale;
  const py = (p) => height * 0.42 - p[1] * scale;
  g.lineWidth = 4;
  g.lineCap = "round";
  g.strokeStyle = highlight ? "#ffa657" : "#e8ecf1";
  g.beginPath();
  for (const [i, j] of bones) {
    g.moveTo(px(joints[i]), py(joints[i]));
    g.lineTo(px(joints[j]), py(joints[j]));
  }
  g.stroke();
  g.fillStyle = g.strokeStyle;
  g.beginPath();
  g.arc(px(joints[3]), py(joints[3]), 8, 0, 2 * Math.PI); // the head
  g.fill();
}

function drawClip(card, now) {
  const canvas = card.el.querySelector(".clip");
  const clip = card.clip;
  if (!clip || clip.frames.length === 0) return;
  const k = Math.floor(((now - card.clipStart) / 1000) * clip.fps) % clip.frames.length;
  const [first, last] = clip.window;
  drawFigure(canvas, clip.frames[k], k >= first && k < last);
  const g = canvas.getContext("2d");
  const n = clip.frames.length;
  g.fillStyle = "#30363d";
  g.fillRect(0, canvas.height - 6, canvas.width, 6);
  g.fillStyle = "#ffa657"; // the matched frames
  g.fillRect((first / n) * canvas.width, canvas.height - 6, ((last - first) / n) * canvas.width, 6);
  g.fillStyle = "#fff";
  g.fillRect((k / n) * canvas.width, canvas.height - 8, 2, 8);
  canvas.dataset.frame = String(k);
}

function animate(now) {
  for (const card of cards.values()) {
    if (!card.el.classList.contains("open")) continue;
    drawFigure(card.el.querySelector(".pose"), card.pose, false);
    drawClip(card, now);
  }
  requestAnimationFrame(animate);
}

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(withToken(`${scheme}://${location.host}/ws`));
  const link = document.getElementById("link");
  ws.onmessage = (message) => {
    const update = JSON.parse(message.data);
    if (update.type === "hello") {
      bones = update.bones;
      return;
    }
    if (update.now !== undefined) clockOffset = update.now - performance.now() / 1000;
    for (const data of update.cards ?? []) showCard(data);
    for (const [performer, joints] of Object.entries(update.poses ?? {})) {
      const card = cards.get(performer);
      if (card) card.pose = decodePose(joints);
    }
    for (const performer of update.gone ?? []) {
      cards.get(performer)?.el.remove();
      cards.delete(performer);
    }
    if (update.link !== undefined) {
      link.textContent = update.link;
      link.classList.remove("down");
    }
    document.getElementById("count").textContent = `${cards.size} performer${cards.size === 1 ? "" : "s"}`;
    document.getElementById("empty").hidden = cards.size > 0;
  };
  ws.onclose = () => {
    link.textContent = "disconnected: trying again";
    link.classList.add("down");
    setTimeout(connect, 1000);
  };
}

setInterval(() => {
  for (const card of cards.values()) if (card.data) drawTimeline(card);
}, 1000);
requestAnimationFrame(animate);
connect();
