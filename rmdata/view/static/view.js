// rmdata view: the list page and the episode page (no framework, no network beyond this server).
"use strict";

const $ = (id) => document.getElementById(id);
const text = (el, s) => { el.textContent = s == null ? "" : String(s); };

async function getJSON(url) {
  const r = await fetch(url);
  const body = await r.json().catch(() => ({ error: `HTTP ${r.status}` }));
  if (!r.ok) throw new Error(body.error || `HTTP ${r.status}`);
  return body;
}

// ------------------------------------------------------------------------------------------------ list
const list = { rows: [], sort: "key", dir: 1 };

function fillSelect(id, values) {
  const sel = $(id);
  for (const v of [...new Set(values)].filter((x) => x !== "").sort()) {
    const o = document.createElement("option");
    o.value = v; o.textContent = v; sel.appendChild(o);
  }
}

function shown() {
  const task = $("f-task").value, success = $("f-success").value, teacher = $("f-teacher").value;
  const verdict = $("f-verdict").value, hints = $("f-hints").value, q = $("f-text").value.toLowerCase();
  const rmin = $("f-rmin").value === "" ? -1 : Number($("f-rmin").value);
  const rmax = $("f-rmax").value === "" ? Infinity : Number($("f-rmax").value);
  const rows = list.rows.filter((r) => {
    if (r.error) return !task && !success && !teacher && !verdict && !hints && (!q || r.key.toLowerCase().includes(q));
    if (task && r.task !== task) return false;
    if (success && (success === "yes") !== r.success) return false;
    if (teacher && r.teacher !== teacher) return false;
    if (verdict && r.verdict !== verdict) return false;
    if (hints && (hints === "yes") !== (r.hints > 0)) return false;
    if (r.rounds < rmin || r.rounds > rmax) return false;
    if (q && !`${r.key} ${r.episode_id} ${r.failure}`.toLowerCase().includes(q)) return false;
    return true;
  });
  const k = list.sort, d = list.dir;
  rows.sort((a, b) => (a[k] < b[k] ? -d : a[k] > b[k] ? d : 0));
  return rows;
}

function renderList() {
  const rows = shown(), body = $("rows"), frag = document.createDocumentFragment();
  for (const r of rows) {
    const tr = document.createElement("tr");
    tr.className = r.error ? "error" : r.success ? "ok" : "fail";
    tr.dataset.key = r.key;
    const a = document.createElement("a");
    a.href = `/episode?f=${encodeURIComponent(r.key)}`; a.textContent = r.key;
    const cells = r.error ? [a, r.error] : [a, r.task, r.success ? "yes" : "no", r.teacher, r.rounds, r.hints,
                                            r.verdict, r.seed, r.failure];
    cells.forEach((c, i) => {
      const td = document.createElement("td");
      if (r.error && i === 1) td.colSpan = 8;
      if (i === 2 && !r.error) td.className = "success";
      if (c instanceof Node) td.appendChild(c); else text(td, c);
      tr.appendChild(td);
    });
    frag.appendChild(tr);
  }
  body.replaceChildren(frag);  // one insertion: thousands of rows lay out once
  const ok = rows.filter((r) => !r.error);
  text($("counts"), `${rows.length} of ${list.total} shown · ${ok.filter((r) => r.success).length} successes · ` +
                    `${list.successes} successes in all · ${list.errors} unreadable`);
  for (const th of document.querySelectorAll("th")) {
    th.className = th.dataset.key === list.sort ? (list.dir > 0 ? "sorted-asc" : "sorted-desc") : "";
  }
}

async function listPage() {
  let data;
  try { data = await getJSON("/api/episodes"); } catch (e) { text($("counts"), `cannot list: ${e.message}`); return; }
  Object.assign(list, { rows: data.rows, total: data.total, errors: data.errors, successes: data.successes });
  text($("root"), data.root);
  const good = data.rows.filter((r) => !r.error);
  fillSelect("f-task", good.map((r) => r.task));
  fillSelect("f-teacher", good.map((r) => r.teacher));
  fillSelect("f-verdict", good.map((r) => r.verdict));
  for (const el of document.querySelectorAll("#filters select, #filters input")) {
    el.addEventListener("input", renderList);
    el.addEventListener("change", renderList);
  }
  for (const th of document.querySelectorAll("th")) {
    th.addEventListener("click", () => {
      list.dir = list.sort === th.dataset.key ? -list.dir : 1; list.sort = th.dataset.key; renderList();
    });
  }
  renderList();
}

// ------------------------------------------------------------------------------------------------ episode
const ep = { data: null, round: 0, folded: false };

function fmtVec(v) { return "[" + v.map((x) => Number(x).toFixed(3)).join(", ") + "]"; }

function renderRound() {
  const d = ep.data, r = d.rounds[ep.round];
  text($("round-label"), `round ${ep.round + 1} / ${d.rounds.length}`);
  const key = encodeURIComponent(d.key);
  if (r.image) {
    $("frame").hidden = false;
    $("frame").src = `/frame?f=${key}&r=${ep.round}`;
    text($("frame-note"), r.image.calibrated ? "parts: box and axes (longitudinal red, binormal green, normal " +
         "blue); gripper white; goal magenta" : "no camera calibration recorded: no overlay");
  } else {
    $("frame").hidden = true; $("frame").removeAttribute("src"); text($("frame-note"), "no image this round");
  }
  text($("user-text"), r.user_text);
  $("hint-box").hidden = !r.hint; text($("hint"), r.hint || "");
  const lines = r.assistant_text.split("\n").filter((l) => l.trim());
  text($("answer-line"), lines.find((l) => l.trim().startsWith("ACTION")) || lines[lines.length - 1] || "(empty)");
  text($("assistant-text"), r.assistant_text);
  if (r.action) {
    text($("action"), `position ${fmtVec(r.action.position)}\nlongitudinal ${fmtVec(r.action.longitudinal)}\n` +
         `binormal ${fmtVec(r.action.binormal)}\ngripper ${r.action.gripper ? "close" : "open"}`);
  } else {
    text($("action"), `did not parse: ${r.parse_error}`);
  }
  const o = r.outcome;
  text($("outcome"), o ? `${o.status}${o.message ? ": " + o.message : ""}${o.success ? " · task success" : ""}`
                       : "not executed");
}

function renderDialogue() {
  const msgs = ep.folded ? ep.data.folded : ep.data.dialogue, box = $("dialogue");
  box.replaceChildren();
  for (const m of msgs) {
    const div = document.createElement("div");
    div.className = `msg ${m.role}`;
    const role = document.createElement("div");
    role.className = "role"; text(role, m.role + (m.hint ? ` (hint: ${m.hint})` : ""));
    const pre = document.createElement("pre");
    text(pre, m.text);
    div.append(role, pre); box.appendChild(div);
  }
  text($("dialogue-kind"), ep.folded ? "folded (training: hints moved into the assistant turns)" : "unfolded");
  text($("toggle-dialogue"), ep.folded ? "show unfolded" : "show folded (training)");
}

function go(delta) {
  const n = ep.data.rounds.length;
  if (!n) return;
  ep.round = Math.max(0, Math.min(n - 1, ep.round + delta));
  renderRound();
}

function goEpisode(key) { if (key) location.href = `/episode?f=${encodeURIComponent(key)}`; }

async function episodePage() {
  const key = new URLSearchParams(location.search).get("f");
  try { ep.data = await getJSON(`/api/episode?f=${encodeURIComponent(key)}`); } catch (e) {
    $("error").hidden = false; text($("error"), `cannot show ${key}: ${e.message}`); text($("title"), key); return;
  }
  const m = ep.data.meta;
  text($("title"), `${m.episode_id} · ${m.task} · ${m.success ? "success" : "failed"}`);
  const teacher = m.teacher.model || m.teacher.name || "", annot = m.annotator.name || m.annotator.kind || "";
  text($("meta"), `${ep.data.key} · seed ${m.seed} · ${m.n_rounds} rounds · teacher ${teacher} · annotator ${annot}` +
                  (m.annotator.verdict ? ` · verdict ${m.annotator.verdict}` : "") + (m.failure ? ` · ${m.failure}` : ""));
  $("prev-ep").hidden = !ep.data.prev; $("next-ep").hidden = !ep.data.next;
  $("prev-ep").onclick = (e) => { e.preventDefault(); goEpisode(ep.data.prev); };
  $("next-ep").onclick = (e) => { e.preventDefault(); goEpisode(ep.data.next); };
  $("prev-round").onclick = () => go(-1);
  $("next-round").onclick = () => go(1);
  $("toggle-dialogue").onclick = () => { ep.folded = !ep.folded; renderDialogue(); };
  document.addEventListener("keydown", (e) => {
    if (e.target.tagName === "INPUT") return;
    if (e.key === "ArrowRight") go(1);
    else if (e.key === "ArrowLeft") go(-1);
    else if (e.key === "j") goEpisode(ep.data.next);
    else if (e.key === "k") goEpisode(ep.data.prev);
    else if (e.key === "f") { ep.folded = !ep.folded; renderDialogue(); }
  });
  $("round").hidden = !ep.data.rounds.length;
  if (ep.data.rounds.length) renderRound();
  renderDialogue();
}

if (document.body.dataset.page === "list") listPage(); else episodePage();
