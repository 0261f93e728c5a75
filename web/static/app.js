// ncs-web's page. It speaks the REST routes of docs/web.md and, for the live charts, the
// telemetry WebSocket /ws in the Foxglove WebSocket protocol (foxglove.websocket.v1).
// Hand-written, no libraries, no build step.
'use strict';

const $ = (id) => document.getElementById(id);

const LEVELS = ['guest', 'operator', 'administrator'];
const POLL_MS = 1000;          // the status (token state) every second
const SLOW_EVERY = 5;          // bookings and the audit log every fifth poll
const WINDOW_S = 10;           // the charts' rolling window
const STALE_MS = 3000;         // no sample for this long: "no telemetry"
const RETRY_MIN_MS = 1000;
const RETRY_MAX_MS = 10000;
const SUBPROTOCOL = 'foxglove.websocket.v1';
const TOPIC_TRACKING = '/loop/tracking';
const TOPIC_INPUT = '/loop/input';
const TOPIC_HEALTH = '/node/health';
const TOPIC_LAW = '/loop/law';
const TOPIC_SUPERVISION = '/loop/supervision';
const TOPIC_ATTRIBUTES = '/loop/attributes';
const TOPIC_ACTUATOR = '/actuator/state';
// Okabe-Ito: told apart also by most colour-blind readers.
const COLOURS = ['#0072b2', '#d55e00', '#009e73', '#cc79a7', '#e69f00', '#56b4e9', '#000000'];

const session = {
  user: null,
  level: 0,
  pollTimer: null,
  polling: false,
  tick: 0,
  auditAfter: 0,
};

// ---------------------------------------------------------------- formatting

function levelName(level) {
  return LEVELS[level] || 'level ' + level;
}

function pad(n) {
  return String(n).padStart(2, '0');
}

function clock(ms) {
  const d = new Date(ms);
  return pad(d.getHours()) + ':' + pad(d.getMinutes()) + ':' + pad(d.getSeconds());
}

function localDateTime(ms) {
  const d = new Date(ms);
  return d.getFullYear() + '-' + pad(d.getMonth() + 1) + '-' + pad(d.getDate()) + ' ' +
    pad(d.getHours()) + ':' + pad(d.getMinutes());
}

function duration(ms) {
  const s = Math.max(0, Math.round(ms / 1000));
  if (s < 60) return s + ' s';
  const m = Math.floor(s / 60);
  if (m < 60) return m + ' min ' + (s % 60) + ' s';
  return Math.floor(m / 60) + ' h ' + (m % 60) + ' min';
}

/// "YYYY-MM-DD HH:MM" in local time to an RFC 3339 instant, or null.
function parseLocal(text) {
  const m = /^\s*(\d{4})-(\d{2})-(\d{2})[ T](\d{2}):(\d{2})\s*$/.exec(text);
  if (!m) return null;
  const d = new Date(+m[1], +m[2] - 1, +m[3], +m[4], +m[5]);
  if (isNaN(d.getTime()) || d.getMonth() !== +m[2] - 1 || d.getDate() !== +m[3]) return null;
  return d.toISOString();
}

// ---------------------------------------------------------------- the responses log

function say(text, kind) {
  const li = document.createElement('li');
  if (kind) li.className = kind;
  const now = new Date();
  const time = document.createElement('time');
  time.dateTime = now.toISOString();
  time.textContent = clock(now.getTime());
  li.append(time, document.createTextNode(text));
  const log = $('log');
  log.prepend(li);
  while (log.children.length > 100) log.lastElementChild.remove();
}

// ---------------------------------------------------------------- REST

class ApiError extends Error {
  constructor(status, message, body) {
    super(message);
    this.status = status;
    this.body = body;
  }
}

/// One call; resolves to {status, data}, rejects with an ApiError carrying the JSON message.
async function api(method, path, body) {
  const init = { method, headers: {}, credentials: 'same-origin', cache: 'no-store' };
  if (body !== undefined) {
    init.headers['Content-Type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  let response;
  try {
    response = await fetch(path, init);
  } catch (error) {
    throw new ApiError(0, 'the service cannot be reached (' + error.message + ')', null);
  }
  const text = await response.text();
  let data = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch (_) {
      data = null;
    }
  }
  if (!response.ok) {
    const message = data && typeof data.message === 'string'
      ? data.message
      : response.status + ' ' + response.statusText;
    throw new ApiError(response.status, message, data);
  }
  return { status: response.status, data: data || {} };
}

function refused(what, error) {
  const code = error.status ? ' (' + error.status + ')' : '';
  say(what + ' refused' + code + ': ' + error.message, 'error');
}

// ---------------------------------------------------------------- views

function showLogin(reason) {
  stopPolling();
  telemetry.stop();
  session.user = null;
  session.auditAfter = 0;
  $('main-view').hidden = true;
  $('whoami').hidden = true;
  $('login-view').hidden = false;
  $('login-error').textContent = reason || '';
  $('audit').tBodies[0].replaceChildren();
  tracking.clear();
  inputs.clear();
  $('login-user').focus();
}

function showMain(status) {
  const wasHidden = $('main-view').hidden;
  session.user = status.you.user;
  session.level = status.you.level;
  $('login-view').hidden = true;
  $('main-view').hidden = false;
  $('whoami').hidden = false;
  $('me').textContent = session.user;
  $('my-level').textContent = levelName(session.level);
  $('audit-section').hidden = session.level < 2;
  render(status);
  if (wasHidden) {
    $('states-title').focus();
    prefillBooking();
    loadBookings();
    if (session.level >= 2) loadAudit();
    telemetry.start();
  }
  startPolling();
}

// ---------------------------------------------------------------- status

function startPolling() {
  if (session.pollTimer === null) {
    session.pollTimer = setInterval(poll, POLL_MS);
  }
}

function stopPolling() {
  if (session.pollTimer !== null) {
    clearInterval(session.pollTimer);
    session.pollTimer = null;
  }
}

async function poll() {
  if (session.polling) return;
  session.polling = true;
  try {
    await refreshStatus();
    session.tick += 1;
    if (session.user && session.tick % SLOW_EVERY === 0) {
      loadBookings();
      if (session.level >= 2) loadAudit();
    }
  } finally {
    session.polling = false;
  }
}

async function refreshStatus() {
  try {
    const { data } = await api('GET', '/api/status');
    $('connection').textContent = '';
    showMain(data);
  } catch (error) {
    if (error.status === 401) {
      if (session.user) showLogin('Your session ended: ' + error.message);
    } else {
      $('connection').textContent = 'Status unavailable: ' + error.message + '; retrying.';
    }
  }
}

function render(status) {
  $('plant-name').textContent = status.plant.name;
  const nodes = status.plant.nodes || [];
  $('states-hint').textContent = status.plant.virtual_time
    ? 'A virtual-time run (ncs sim --serve): it follows its experiment file, so the service ' +
      'refuses main-state commands and parameter changes.'
    : (nodes.length
      ? 'Commands go to ' + nodes.join(', ') + '. '
      : 'No nodes attached: main-state commands cannot be sent. ') +
      'Start, stop, hold and resume need the token; an emergency stop needs an operator, ' +
      'token or not. Each node acknowledges a command with its state; a node that does not answer is named.';

  const h = status.holder;
  $('holder').textContent = h
    ? h.user + ' holds the token since ' + clock(h.since) + ', at most until ' +
      clock(h.deadline) + ' (' + duration(h.deadline - status.now) + ' left).'
    : 'Nobody holds the token.';

  const you = status.you;
  let mine;
  if (you.holds_token) mine = 'You hold the token.';
  else if (you.queue_position) mine = 'You are number ' + you.queue_position + ' in the queue.';
  else if (you.level < 1) mine = 'As a guest you watch only.';
  else mine = 'You do not hold the token.';
  $('you').textContent = mine;

  const queue = $('queue');
  queue.replaceChildren(...status.queue.map((q) => {
    const li = document.createElement('li');
    li.textContent = q.user + ', ' + levelName(q.level) + ', waiting since ' + clock(q.since) +
      (q.user === you.user ? ' (you)' : '');
    if (q.user === you.user) li.className = 'me';
    return li;
  }));
  $('queue-empty').hidden = status.queue.length > 0;

  const focused = document.activeElement;
  const queued = you.queue_position !== null && you.queue_position !== undefined;
  $('token-request').hidden = you.holds_token || queued || you.level < 1;
  $('token-release').hidden = !you.holds_token;
  $('token-leave').hidden = !queued;
  $('token-extend').hidden = !you.holds_token;
  $('token-preempt').hidden = you.level < 2 || you.holds_token || !h;
  // A keyboard user whose button just went away lands on its replacement, not on the body.
  if (focused && focused.closest('#token-buttons') && focused.hidden) {
    const next = [...$('token-buttons').querySelectorAll('button')].find((b) => !b.hidden);
    if (next) next.focus();
  }

  renderLaw(status.law, you.level);
  liveState.setLaws(status.law);
  for (const notice of status.notices || []) say(noticeText(notice), 'notice');
}

function renderLaw(law, level) {
  const table = $('parameters');
  const form = $('parameter-form');
  if (!law) {
    $('law-name').textContent = 'No controller law known (the service runs without an experiment file).';
    table.hidden = true;
    form.hidden = true;
    $('mode-form').hidden = true;
    return;
  }
  $('mode-form').hidden = false;
  $('law-name').textContent = 'Law: ' + law.name;
  const rows = law.parameters.map((p) => {
    const tr = document.createElement('tr');
    const name = document.createElement('td');
    name.textContent = p.name;
    name.title = p.description;
    const value = document.createElement('td');
    value.className = 'num';
    value.textContent = String(p.value);
    const range = document.createElement('td');
    range.className = 'num';
    range.textContent = '[' + p.min + ', ' + p.max + ']' + (p.integer ? ' whole' : '');
    tr.append(name, value, range);
    return tr;
  });
  table.tBodies[0].replaceChildren(...rows);
  table.hidden = rows.length === 0;
  const select = $('parameter-name');
  const names = law.parameters.map((p) => p.name);
  const shown = [...select.options].map((o) => o.value);
  if (names.join('\n') !== shown.join('\n')) {
    const keep = select.value;
    select.replaceChildren(...law.parameters.map((p) => {
      const option = document.createElement('option');
      option.value = p.name;
      option.textContent = p.name + ' (' + p.description + ')';
      return option;
    }));
    if (names.includes(keep)) select.value = keep;
  }
  form.hidden = names.length === 0 || level < 1;
  renderLawControls(law, level);
}

/// The law selector (`set-law`, the experiment's strategies) and the set-point form
/// (`set-reference`, one field per output), for operators.
function renderLawControls(law, level) {
  const strategies = law.strategies || [];
  const select = $('law-strategy');
  const shown = [...select.options].map((o) => o.value);
  if (strategies.join('\n') !== shown.join('\n')) {
    select.replaceChildren(...strategies.map((name) => {
      const option = document.createElement('option');
      option.value = name;
      option.textContent = name;
      return option;
    }));
  }
  $('law-form').hidden = level < 1 || strategies.length < 2;
  const fields = $('reference-fields');
  const outputs = law.outputs || 0;
  if (fields.querySelectorAll('input').length !== outputs) {
    const parts = [];
    for (let i = 0; i < outputs; i += 1) {
      const label = document.createElement('label');
      label.htmlFor = 'reference-' + i;
      label.textContent = 'r[' + i + ']';
      const input = document.createElement('input');
      input.id = 'reference-' + i;
      input.inputMode = 'decimal';
      input.size = 8;
      parts.push(label, input);
    }
    fields.replaceChildren(...parts);
  }
  $('reference-form').hidden = level < 1 || outputs === 0;
}

/// A token notice of the status ("token-granted: Request, until 1767000000000") with its
/// instants as local clock times.
function noticeText(notice) {
  const detail = String(notice.message).replace(/\b\d{12,}\b/g, (ms) => clock(Number(ms)));
  return notice.kind + ': ' + detail;
}

// ---------------------------------------------------------------- token and commands

async function tokenAction(method, path, what, done) {
  try {
    const answer = await api(method, path);
    say(done(answer), 'ok');
  } catch (error) {
    refused(what, error);
  }
  await refreshStatus();
}

async function sendCommand(name, extra) {
  try {
    const { data } = await api('POST', '/api/command', Object.assign({ command: name }, extra));
    if (data.outcome) {
      say(name + ': acknowledged by the controller, applied from tick ' +
        (data.effective_tick === null ? '(none: the run is not ticking)' : data.effective_tick) +
        ' (' + data.copies + ' cop' + (data.copies === 1 ? 'y' : 'ies') + ' sent)', 'ok');
      return;
    }
    const failed = data.failed && data.failed.length ? '; not sent: ' + data.failed.join('; ') : '';
    say(name + ': sent ' + data.sent + ' datagram' + (data.sent === 1 ? '' : 's') + failed +
      '; ' + nodeAnswers(data.nodes), 'ok');
  } catch (error) {
    refused(name, error);
    if (error.body && error.body.nodes) say(name + ': ' + nodeAnswers(error.body.nodes), 'error');
  }
}

/// Each node's answer to a main-state command: "acknowledged by controller (running), ...".
function nodeAnswers(nodes) {
  if (!nodes || nodes.length === 0) return 'no node answered';
  const answered = nodes.filter((n) => n.acknowledged).map((n) =>
    n.node + ' (' + n.state + (n.outcome === 'refused' ? ', refused: ' + n.reason : '') + ')');
  const silent = nodes.filter((n) => !n.acknowledged).map((n) => n.node);
  return (answered.length ? 'acknowledged by ' + answered.join(', ') : '') +
    (silent.length ? (answered.length ? '; ' : '') + 'no answer from ' + silent.join(', ') : '');
}

// ---------------------------------------------------------------- bookings

function prefillBooking() {
  const start = $('booking-start');
  const end = $('booking-end');
  if (start.value || end.value) return;
  const next = new Date();
  next.setMinutes(0, 0, 0);
  next.setHours(next.getHours() + 1);
  start.value = localDateTime(next.getTime());
  end.value = localDateTime(next.getTime() + 3600 * 1000);
}

async function loadBookings() {
  let list;
  try {
    list = (await api('GET', '/api/bookings')).data.bookings;
  } catch (error) {
    if (error.status === 401) return;
    $('bookings-empty').textContent = 'Bookings unavailable: ' + error.message;
    $('bookings-empty').hidden = false;
    return;
  }
  const body = $('bookings').tBodies[0];
  const focusedId = document.activeElement && document.activeElement.dataset.booking;
  body.replaceChildren(...list.map((b) => {
    const tr = document.createElement('tr');
    for (const text of [String(b.id), b.user, localDateTime(b.start), localDateTime(b.end)]) {
      const td = document.createElement('td');
      td.textContent = text;
      tr.append(td);
    }
    const td = document.createElement('td');
    if (b.user === session.user || session.level >= 2) {
      const button = document.createElement('button');
      button.type = 'button';
      button.textContent = 'Cancel';
      button.dataset.booking = String(b.id);
      button.setAttribute('aria-label', 'Cancel booking ' + b.id + ' of ' + b.user);
      td.append(button);
    }
    tr.append(td);
    return tr;
  }));
  $('bookings').hidden = list.length === 0;
  $('bookings-empty').textContent = 'No bookings.';
  $('bookings-empty').hidden = list.length > 0;
  if (focusedId) {
    const again = body.querySelector('[data-booking="' + focusedId + '"]');
    if (again) again.focus();
  }
  calendar.bookings = list;
  renderCalendar();
}

// ---------------------------------------------------------------- booking calendar

/// The week shown (its Monday at 00:00 local time), the bookings and the focused cell.
const calendar = { weekStart: mondayOf(Date.now()), bookings: [], day: null, hour: null };

function mondayOf(ms) {
  const d = new Date(ms);
  d.setHours(0, 0, 0, 0);
  d.setDate(d.getDate() - ((d.getDay() + 6) % 7));
  return d.getTime();
}

/// The start of hour `hour` of day `day` (0 Monday) of the week shown.
function slotStart(day, hour) {
  const d = new Date(calendar.weekStart);
  d.setDate(d.getDate() + day);
  d.setHours(hour, 0, 0, 0);
  return d.getTime();
}

/// A week of hour slots: each cell names the booking over it, or is free (a future free
/// hour books with Enter). One cell is in the tab order; the arrow keys move between cells.
function renderCalendar() {
  const table = $('calendar');
  const days = ['Mon', 'Tue', 'Wed', 'Thu', 'Fri', 'Sat', 'Sun'];
  const head = document.createElement('tr');
  const corner = document.createElement('th');
  corner.scope = 'col';
  corner.textContent = 'hour';
  head.append(corner);
  for (let day = 0; day < 7; day += 1) {
    const th = document.createElement('th');
    th.scope = 'col';
    const date = new Date(slotStart(day, 0));
    th.textContent = days[day] + ' ' + pad(date.getDate()) + '/' + pad(date.getMonth() + 1);
    head.append(th);
  }
  table.tHead.replaceChildren(head);
  const now = Date.now();
  if (calendar.day === null) {
    const today = new Date(now);
    calendar.day = (today.getDay() + 6) % 7;
    calendar.hour = Math.min(23, today.getHours() + 1);
  }
  const hadFocus = table.contains(document.activeElement);
  const rows = [];
  for (let hour = 0; hour < 24; hour += 1) {
    const tr = document.createElement('tr');
    const th = document.createElement('th');
    th.scope = 'row';
    th.textContent = pad(hour) + ':00';
    tr.append(th);
    for (let day = 0; day < 7; day += 1) {
      const start = slotStart(day, hour);
      const end = start + 3600 * 1000;
      const booking = calendar.bookings.find((b) => b.start < end && b.end > start);
      const td = document.createElement('td');
      td.dataset.day = String(day);
      td.dataset.hour = String(hour);
      td.tabIndex = day === calendar.day && hour === calendar.hour ? 0 : -1;
      const when = days[day] + ' ' + localDateTime(start);
      if (booking) {
        td.textContent = booking.user;
        td.className = 'booked' + (booking.user === session.user ? ' mine' : '');
        td.setAttribute('aria-label', when + ': booked by ' + booking.user + ' (#' + booking.id + ')');
      } else if (end <= now) {
        td.className = 'past';
        td.setAttribute('aria-label', when + ': past');
      } else {
        td.className = 'free';
        td.setAttribute('aria-label', when + ': free, Enter books it');
      }
      tr.append(td);
    }
    rows.push(tr);
  }
  table.tBodies[0].replaceChildren(...rows);
  if (hadFocus) focusCalendarCell();
}

function focusCalendarCell() {
  const cell = $('calendar').querySelector('td[data-day="' + calendar.day + '"][data-hour="' + calendar.hour + '"]');
  if (cell) cell.focus();
}

function moveCalendar(day, hour) {
  calendar.day = Math.max(0, Math.min(6, day));
  calendar.hour = Math.max(0, Math.min(23, hour));
  for (const td of $('calendar').querySelectorAll('td')) {
    td.tabIndex = Number(td.dataset.day) === calendar.day && Number(td.dataset.hour) === calendar.hour ? 0 : -1;
  }
  focusCalendarCell();
}

async function bookCalendarCell(cell) {
  if (!cell || !cell.classList.contains('free')) return;
  const start = slotStart(Number(cell.dataset.day), Number(cell.dataset.hour));
  $('booking-start').value = localDateTime(start);
  $('booking-end').value = localDateTime(start + 3600 * 1000);
  await book(new Event('submit'));
  focusCalendarCell();
}

function calendarKey(event) {
  const cell = event.target.closest('td[data-day]');
  if (!cell) return;
  const moves = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] };
  if (moves[event.key]) {
    event.preventDefault();
    moveCalendar(calendar.day + moves[event.key][0], calendar.hour + moves[event.key][1]);
  } else if (event.key === 'Enter' || event.key === ' ') {
    event.preventDefault();
    bookCalendarCell(cell);
  }
}

function shiftCalendarWeek(weeks) {
  const d = new Date(calendar.weekStart);
  d.setDate(d.getDate() + 7 * weeks);
  calendar.weekStart = mondayOf(d.getTime());
  renderCalendar();
}

async function book(event) {
  event.preventDefault();
  const start = parseLocal($('booking-start').value);
  const end = parseLocal($('booking-end').value);
  if (!start || !end) {
    const text = 'Write the start and the end as YYYY-MM-DD HH:MM (local time).';
    $('booking-message').textContent = text;
    $('booking-message').className = 'error';
    say('booking: ' + text, 'error');
    return;
  }
  const message = $('booking-message');
  try {
    const { data } = await api('POST', '/api/bookings', { start, end });
    const text = 'booked #' + data.id + ': ' + localDateTime(data.start) + ' to ' + localDateTime(data.end);
    message.textContent = text;
    message.className = 'ok';
    say(text, 'ok');
  } catch (error) {
    message.textContent = 'Refused' + (error.status ? ' (' + error.status + ')' : '') + ': ' + error.message;
    message.className = 'error';
    refused('booking', error);
  }
  await loadBookings();
}

async function cancelBooking(id) {
  try {
    const { data } = await api('DELETE', '/api/bookings/' + encodeURIComponent(id));
    say(data.message || 'booking ' + id + ' cancelled', 'ok');
  } catch (error) {
    refused('cancelling booking ' + id, error);
  }
  await loadBookings();
  $('booking-start').focus();
}

// ---------------------------------------------------------------- audit log

async function loadAudit() {
  let entries;
  try {
    entries = (await api('GET', '/api/audit?limit=200&after=' + session.auditAfter)).data.entries;
  } catch (error) {
    if (error.status === 403) $('audit-section').hidden = true;
    return;
  }
  const body = $('audit').tBodies[0];
  for (const e of entries) {
    const tr = document.createElement('tr');
    for (const text of [String(e.id), localDateTime(e.at) + ':' + pad(new Date(e.at).getSeconds()), e.user, e.kind, e.detail]) {
      const td = document.createElement('td');
      td.textContent = text;
      tr.append(td);
    }
    body.prepend(tr);
    session.auditAfter = Math.max(session.auditAfter, e.id);
  }
  while (body.rows.length > 500) body.lastElementChild.remove();
}

// ---------------------------------------------------------------- charts

function niceStep(span, count) {
  const raw = span / count;
  const power = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 2.5, 5, 10]) {
    if (m * power >= raw) return m * power;
  }
  return 10 * power;
}

function tickLabel(v, step) {
  const digits = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  return v.toFixed(Math.min(digits, 6));
}

/// A line chart of a rolling window: series by key, time in seconds on x.
class Chart {
  constructor(canvas, legend) {
    this.canvas = canvas;
    this.legend = legend;
    this.aspect = canvas.height / canvas.width;
    this.series = new Map();
    this.tMax = -Infinity;
    this.dirty = true;
  }

  clear() {
    this.series.clear();
    this.legend.replaceChildren();
    this.tMax = -Infinity;
    this.dirty = true;
  }

  ensure(key, label, colour, dashed) {
    if (this.series.has(key)) return;
    this.series.set(key, { label, colour, dashed, t: [], v: [] });
    const li = document.createElement('li');
    const swatch = document.createElement('span');
    swatch.className = 'swatch' + (dashed ? ' dashed' : '');
    swatch.style.borderTopColor = colour;
    li.append(swatch, document.createTextNode(label));
    li.dataset.series = key;
    this.legend.append(li);
  }

  push(key, t, v) {
    const s = this.series.get(key);
    if (!s || !Number.isFinite(t) || !Number.isFinite(v)) return;
    if (t < this.tMax - WINDOW_S) {
      // Time went back by more than the window: a new run. Start the window over.
      for (const other of this.series.values()) {
        other.t.length = 0;
        other.v.length = 0;
      }
      this.tMax = t;
    }
    s.t.push(t);
    s.v.push(v);
    if (t > this.tMax) this.tMax = t;
    let drop = 0;
    while (drop < s.t.length && s.t[drop] < this.tMax - WINDOW_S - 1) drop += 1;
    if (drop > 0) {
      s.t.splice(0, drop);
      s.v.splice(0, drop);
    }
    this.dirty = true;
  }

  points() {
    let n = 0;
    for (const s of this.series.values()) n += s.t.length;
    return n;
  }

  draw() {
    if (!this.dirty) return;
    this.dirty = false;
    const canvas = this.canvas;
    const ratio = window.devicePixelRatio || 1;
    const cssWidth = canvas.clientWidth || canvas.width;
    const cssHeight = Math.round(cssWidth * this.aspect);
    if (canvas.width !== Math.round(cssWidth * ratio)) {
      canvas.width = Math.round(cssWidth * ratio);
      canvas.height = Math.round(cssHeight * ratio);
    }
    const ctx = canvas.getContext('2d');
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.clearRect(0, 0, cssWidth, cssHeight);
    const left = 56;
    const right = 20;
    const top = 10;
    const bottom = 26;
    const w = cssWidth - left - right;
    const h = cssHeight - top - bottom;
    const t1 = Number.isFinite(this.tMax) ? this.tMax : WINDOW_S;
    const t0 = t1 - WINDOW_S;
    let lo = Infinity;
    let hi = -Infinity;
    for (const s of this.series.values()) {
      for (let i = 0; i < s.t.length; i += 1) {
        if (s.t[i] < t0) continue;
        if (s.v[i] < lo) lo = s.v[i];
        if (s.v[i] > hi) hi = s.v[i];
      }
    }
    const empty = !Number.isFinite(lo);
    if (empty) {
      lo = -1;
      hi = 1;
    } else if (hi - lo < 1e-9) {
      const d = Math.max(Math.abs(hi) * 0.1, 1e-3);
      lo -= d;
      hi += d;
    } else {
      const pad5 = (hi - lo) * 0.05;
      lo -= pad5;
      hi += pad5;
    }
    const x = (t) => left + ((t - t0) / WINDOW_S) * w;
    const y = (v) => top + (1 - (v - lo) / (hi - lo)) * h;

    ctx.font = '12px system-ui, "DejaVu Sans", sans-serif';
    ctx.lineWidth = 1;
    ctx.setLineDash([]);
    ctx.strokeStyle = '#d8dee4';
    ctx.fillStyle = '#57606a';
    ctx.textAlign = 'right';
    ctx.textBaseline = 'middle';
    const yStep = niceStep(hi - lo, 4);
    for (let v = Math.ceil(lo / yStep) * yStep; v <= hi + 1e-12; v += yStep) {
      ctx.beginPath();
      ctx.moveTo(left, y(v));
      ctx.lineTo(left + w, y(v));
      ctx.stroke();
      ctx.fillText(tickLabel(v, yStep), left - 6, y(v));
    }
    ctx.textAlign = 'center';
    ctx.textBaseline = 'top';
    for (let t = Math.ceil(t0 / 2) * 2; t <= t1 + 1e-9; t += 2) {
      ctx.beginPath();
      ctx.moveTo(x(t), top);
      ctx.lineTo(x(t), top + h);
      ctx.stroke();
      ctx.fillText(t.toFixed(0) + ' s', x(t), top + h + 6);
    }
    ctx.strokeStyle = '#57606a';
    ctx.strokeRect(left, top, w, h);

    ctx.save();
    ctx.beginPath();
    ctx.rect(left, top, w, h);
    ctx.clip();
    ctx.lineWidth = 1.8;
    for (const s of this.series.values()) {
      ctx.strokeStyle = s.colour;
      ctx.setLineDash(s.dashed ? [7, 5] : []);
      ctx.beginPath();
      let started = false;
      for (let i = 0; i < s.t.length; i += 1) {
        if (s.t[i] < t0 - 1) continue;
        if (started) ctx.lineTo(x(s.t[i]), y(s.v[i]));
        else ctx.moveTo(x(s.t[i]), y(s.v[i]));
        started = true;
      }
      ctx.stroke();
    }
    ctx.restore();
    if (empty) {
      ctx.fillStyle = '#57606a';
      ctx.textAlign = 'center';
      ctx.textBaseline = 'middle';
      ctx.fillText('no data', left + w / 2, top + h / 2);
    }
  }
}

const tracking = new Chart($('chart-tracking'), $('legend-tracking'));
const inputs = new Chart($('chart-input'), $('legend-input'));

function frame() {
  tracking.draw();
  inputs.draw();
  telemetry.checkStale();
  requestAnimationFrame(frame);
}

// ---------------------------------------------------------------- live state (law, attributes, actuator)

/// A number for a table: a few significant digits, '-' when absent.
function fmt(v, digits = 4) {
  return Number.isFinite(v) ? String(Number(v.toPrecision(digits))) : '-';
}

/// The live state panel, from its own telemetry topics; ranges from the service's status.
const liveState = {
  topics: [TOPIC_LAW, TOPIC_SUPERVISION, TOPIC_ATTRIBUTES, TOPIC_ACTUATOR, TOPIC_HEALTH],
  laws: new Map(),     // strategy name -> [{name, min, max, integer}]
  health: new Map(),   // node -> its last /node/health sample
  lastLaw: null,
  // The latest step attributes by output, as the page has shown them (for the browser tests).
  attributes: [],

  setLaws(law) {
    this.laws.clear();
    if (!law) return;
    for (const [name, parameters] of Object.entries(law.laws || {})) this.laws.set(name, parameters);
    if (!this.laws.has(law.name)) this.laws.set(law.name, law.parameters || []);
    if (this.lastLaw) this.onLaw(this.lastLaw);
  },

  onSample(topic, sample) {
    $('live-state-status').textContent = '(live)';
    if (topic === TOPIC_LAW) this.onLaw(sample);
    else if (topic === TOPIC_SUPERVISION) this.onSupervision(sample);
    else if (topic === TOPIC_ATTRIBUTES) this.onAttributes(sample);
    else if (topic === TOPIC_ACTUATOR) this.onActuator(sample);
    else if (topic === TOPIC_HEALTH) this.onHealth(sample);
  },

  onLaw(sample) {
    this.lastLaw = sample;
    $('live-law').textContent = 'Law: ' + sample.law;
    const ranges = new Map((this.laws.get(sample.law) || []).map((p) => [p.name, p]));
    const rows = (sample.parameters || []).map((p) => {
      const tr = document.createElement('tr');
      const range = ranges.get(p.name);
      const cells = [p.name, fmt(p.value, 6),
        range ? '[' + range.min + ', ' + range.max + ']' + (range.integer ? ' whole' : '') : 'unknown'];
      for (const [i, text] of cells.entries()) {
        const td = document.createElement('td');
        if (i > 0) td.className = 'num';
        td.textContent = text;
        tr.append(td);
      }
      return tr;
    });
    const table = $('live-parameters');
    table.tBodies[0].replaceChildren(...rows);
    table.hidden = rows.length === 0;
  },

  onSupervision(s) {
    const el = $('live-supervision');
    const modes = ['ALL-OFF', 'MRFC', 'MRAFC'];
    const mode = (s.mode || []).map((m) => modes[m] || String(m)).join(', ');
    const ym = (s.y_m || []).map((v) => fmt(v)).join(', ');
    const gains = (s.gains || []).map((g) => g.map((v) => fmt(v, 3)).join('/')).join('; ');
    el.textContent = 'Supervision: mode ' + mode + '; reference model y_m ' + ym +
      '; gains K_P/K_I/K_D ' + gains + '; safety: ' + s.safety_refused + ' refused, ' +
      s.safety_fallbacks + ' fallbacks' + (s.safety_latched ? ', fallback latched' : '');
    el.className = s.safety_latched ? 'latched' : '';
  },

  onAttributes(sample) {
    this.attributes = sample.outputs || [];
    const rows = this.attributes.map((a) => {
      const tr = document.createElement('tr');
      const cells = ['y[' + a.output + ']', String(a.step_k), fmt(a.target),
        fmt(a.rise_time_s) + ' s', fmt(a.settling_time_s) + ' s', fmt(a.overshoot * 100, 3) + ' %',
        fmt(a.offset * 100, 3) + ' %', a.peak_time_s === null ? '-' : fmt(a.peak_time_s) + ' s'];
      for (const [i, text] of cells.entries()) {
        const td = document.createElement('td');
        if (i > 0) td.className = 'num';
        td.textContent = text;
        tr.append(td);
      }
      return tr;
    });
    const table = $('attributes');
    table.tBodies[0].replaceChildren(...rows);
    table.hidden = rows.length === 0;
    $('attributes-empty').hidden = rows.length > 0;
  },

  onActuator(a) {
    const el = $('actuator-state');
    const u = (a.u || []).map((v) => fmt(v)).join(', ');
    const watchdog = a.watchdog_left_ms === null ? 'not armed' : 'trips in ' + fmt(a.watchdog_left_ms, 3) + ' ms';
    el.textContent = 'State ' + a.state + '; applied [' + u + '] from ' + a.source + '; buffer ' +
      a.buffer_depth + ' steps, ' + a.steps_left + ' left; fallback ticks ' + a.fallback_ticks +
      ', hold ticks ' + a.hold_ticks + ', underruns ' + a.underruns + '; watchdog ' + watchdog +
      ' (' + a.watchdog_trips + ' trips)';
    el.className = a.source === 'fallback' || a.source === 'safe' ? 'fallback' : '';
  },

  onHealth(h) {
    this.health.set(h.node, h);
    $('node-health').textContent = [...this.health.values()].map((n) => n.node + ': lateness p99 ' +
      fmt(n.lateness_p99_us, 3) + ' µs, ' + n.deadline_misses + ' deadline misses').join('; ');
  },
};

// ---------------------------------------------------------------- telemetry (Foxglove WebSocket)

const telemetry = {
  ws: null,
  running: false,
  retryMs: RETRY_MIN_MS,
  timer: null,
  channels: new Map(),   // channel id -> channel
  subscriptions: new Map(), // subscription id -> topic
  nextSubscription: 1,
  lastSample: 0,
  live: false,

  start() {
    if (this.running) return;
    this.running = true;
    this.retryMs = RETRY_MIN_MS;
    this.connect();
  },

  stop() {
    this.running = false;
    clearTimeout(this.timer);
    this.timer = null;
    this.channels.clear();
    this.subscriptions.clear();
    this.nextSubscription = 1;
    if (this.ws) {
      const ws = this.ws;
      this.ws = null;
      ws.close(1000, 'logged out');
    }
    this.show('no telemetry', false);
  },

  show(text, live) {
    const el = $('telemetry');
    el.textContent = text;
    el.className = 'telemetry ' + (live ? 'live' : 'off');
    this.live = live;
  },

  connect() {
    if (!this.running) return;
    const url = (location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + '/ws';
    let ws;
    try {
      ws = new WebSocket(url, [SUBPROTOCOL]);
    } catch (error) {
      this.retry('cannot open ' + url + ' (' + error.message + ')');
      return;
    }
    ws.binaryType = 'arraybuffer';
    this.ws = ws;
    this.channels.clear();
    this.subscriptions.clear();
    this.nextSubscription = 1;   // subscription ids are the connection's
    this.show('no telemetry: connecting to /ws', false);
    ws.onopen = () => {
      if (this.ws === ws) this.show('no telemetry yet: connected, waiting for the channels', false);
    };
    ws.onmessage = (event) => {
      if (this.ws !== ws) return;
      if (typeof event.data === 'string') this.onText(ws, event.data);
      else this.onBinary(event.data);
    };
    ws.onclose = (event) => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.retry('/ws ' + (event.code === 1006 ? 'absent or closed' : 'closed (' + event.code + ')'));
    };
  },

  retry(why) {
    if (!this.running) return;
    const wait = this.retryMs;
    this.show('no telemetry: ' + why + '; retrying in ' + Math.round(wait / 1000) + ' s', false);
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.connect(), wait);
    this.retryMs = Math.min(this.retryMs * 2, RETRY_MAX_MS);
  },

  onText(ws, text) {
    let message;
    try {
      message = JSON.parse(text);
    } catch (_) {
      return;
    }
    switch (message.op) {
      case 'advertise': {
        const wanted = [];
        for (const channel of message.channels || []) {
          this.channels.set(channel.id, channel);
          const taken = [...this.subscriptions.values()].some((s) => s.topic === channel.topic);
          const chart = channel.topic === TOPIC_TRACKING || channel.topic === TOPIC_INPUT;
          if ((chart || liveState.topics.includes(channel.topic)) &&
              channel.encoding === 'json' && !taken) {
            const id = this.nextSubscription++;
            this.subscriptions.set(id, { topic: channel.topic, channel: channel.id });
            wanted.push({ id, channelId: channel.id });
          }
        }
        if (wanted.length) {
          ws.send(JSON.stringify({ op: 'subscribe', subscriptions: wanted }));
          this.retryMs = RETRY_MIN_MS;
          this.show('no telemetry yet: subscribed to ' + this.chartTopics().join(', '), false);
        }
        break;
      }
      case 'unadvertise':
        for (const id of message.channelIds || []) {
          this.channels.delete(id);
          for (const [sub, s] of this.subscriptions) {
            if (s.channel === id) this.subscriptions.delete(sub);
          }
        }
        break;
      case 'status':
        say('telemetry: ' + message.message, message.level >= 2 ? 'error' : '');
        break;
      default:
        break;
    }
  },

  onBinary(buffer) {
    if (!(buffer instanceof ArrayBuffer) || buffer.byteLength < 13) return;
    const view = new DataView(buffer);
    if (view.getUint8(0) !== 0x01) return;
    const subscription = this.subscriptions.get(view.getUint32(1, true));
    if (!subscription) return;
    const stampS = Number(view.getBigUint64(5, true)) / 1e9;
    let sample;
    try {
      sample = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 13)));
    } catch (_) {
      return;
    }
    const t = Number.isFinite(sample.t_s) ? sample.t_s : stampS;
    if (subscription.topic === TOPIC_TRACKING) {
      const ys = Array.isArray(sample.y) ? sample.y : [];
      const rs = Array.isArray(sample.r) ? sample.r : [];
      // Each output next to its reference, in the same colour, the reference dashed.
      for (let i = 0; i < Math.max(ys.length, rs.length); i += 1) {
        const colour = COLOURS[i % COLOURS.length];
        if (i < ys.length) {
          tracking.ensure('y' + i, 'y[' + i + '] output', colour, false);
          tracking.push('y' + i, t, ys[i]);
        }
        if (i < rs.length) {
          tracking.ensure('r' + i, 'r[' + i + '] reference', colour, true);
          tracking.push('r' + i, t, rs[i]);
        }
      }
    } else if (subscription.topic === TOPIC_INPUT) {
      const us = Array.isArray(sample.u) ? sample.u : [];
      us.forEach((v, i) => {
        inputs.ensure('u' + i, 'u[' + i + '] input', COLOURS[i % COLOURS.length], false);
        inputs.push('u' + i, t, v);
      });
    } else {
      liveState.onSample(subscription.topic, sample);
      return;
    }
    this.lastSample = performance.now();
    if (!this.live) this.show('live: ' + this.chartTopics().join(', '), true);
  },

  /// The charts' topics subscribed to (the live state panel says its own).
  chartTopics() {
    const topics = [...new Set([...this.subscriptions.values()].map((s) => s.topic))];
    return topics.filter((topic) => topic === TOPIC_TRACKING || topic === TOPIC_INPUT);
  },

  checkStale() {
    if (this.live && this.ws && performance.now() - this.lastSample > STALE_MS) {
      this.show('no telemetry: no samples for ' + STALE_MS / 1000 + ' s', false);
    }
  },
};

// ---------------------------------------------------------------- wiring

document.addEventListener('securitypolicyviolation', (event) => {
  say('blocked by the page\'s security policy: ' + event.violatedDirective + ' ' + event.blockedURI, 'error');
});

$('login-form').addEventListener('submit', async (event) => {
  event.preventDefault();
  $('login-error').textContent = '';
  const user = $('login-user').value;
  const password = $('login-password').value;
  try {
    const { data } = await api('POST', '/api/login', { user, password });
    $('login-password').value = '';
    say('logged in as ' + data.user + ' (' + levelName(data.level) + ')', 'ok');
    await refreshStatus();
  } catch (error) {
    $('login-error').textContent = error.message;
    $('login-password').select();
  }
});

$('logout').addEventListener('click', async () => {
  try {
    await api('POST', '/api/logout');
  } catch (error) {
    if (error.status !== 401) {
      refused('logout', error);
      return;
    }
  }
  showLogin('Logged out.');
});

for (const button of document.querySelectorAll('button.command')) {
  button.addEventListener('click', () => sendCommand(button.dataset.command));
}

$('token-request').addEventListener('click', () => tokenAction('POST', '/api/token', 'token request',
  ({ status, data }) => status === 202
    ? 'token requested: you are number ' + data.queue_position + ' in the queue'
    : 'token granted, at most until ' + clock(data.deadline)));
$('token-release').addEventListener('click', () => tokenAction('DELETE', '/api/token', 'release',
  () => 'token released'));
$('token-leave').addEventListener('click', () => tokenAction('DELETE', '/api/token', 'leaving the queue',
  () => 'left the queue'));
$('token-extend').addEventListener('click', () => tokenAction('POST', '/api/token/extend', 'extension',
  ({ data }) => 'token extended, at most until ' + clock(data.deadline)));
$('token-preempt').addEventListener('click', () => tokenAction('POST', '/api/token/preempt', 'pre-emption',
  ({ data }) => 'token taken over, at most until ' + clock(data.deadline)));

$('parameter-form').addEventListener('submit', (event) => {
  event.preventDefault();
  const text = $('parameter-value').value.trim();
  const value = Number(text);
  if (text === '' || !Number.isFinite(value)) {
    say('set-parameter: ' + JSON.stringify(text) + ' is not a number', 'error');
    return;
  }
  sendCommand('set-parameter', { name: $('parameter-name').value, value });
});

$('mode-form').addEventListener('submit', (event) => {
  event.preventDefault();
  sendCommand('set-control-mode', { mode: Number($('control-mode').value) });
});
$('rearm').addEventListener('click', () => sendCommand('rearm', {}));
$('law-form').addEventListener('submit', (event) => {
  event.preventDefault();
  sendCommand('set-law', { strategy: $('law-strategy').value });
});
$('reference-form').addEventListener('submit', (event) => {
  event.preventDefault();
  const texts = [...$('reference-fields').querySelectorAll('input')].map((i) => i.value.trim());
  const values = texts.map(Number);
  const bad = texts.findIndex((t, i) => t === '' || !Number.isFinite(values[i]));
  if (bad >= 0) {
    say('set-reference: r[' + bad + '] ' + JSON.stringify(texts[bad]) + ' is not a number', 'error');
    return;
  }
  sendCommand('set-reference', { values });
});
$('calendar').addEventListener('keydown', calendarKey);
$('calendar').addEventListener('click', (event) => {
  const cell = event.target.closest('td[data-day]');
  if (!cell) return;
  moveCalendar(Number(cell.dataset.day), Number(cell.dataset.hour));
  bookCalendarCell(cell);
});
$('calendar-previous').addEventListener('click', () => shiftCalendarWeek(-1));
$('calendar-next').addEventListener('click', () => shiftCalendarWeek(1));

$('booking-form').addEventListener('submit', book);
$('bookings').addEventListener('click', (event) => {
  const button = event.target.closest('button[data-booking]');
  if (button) cancelBooking(button.dataset.booking);
});
$('audit-refresh').addEventListener('click', loadAudit);

telemetry.show('no telemetry', false);
requestAnimationFrame(frame);
refreshStatus().then(() => {
  if (!session.user) showLogin('');
});
