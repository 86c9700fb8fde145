import { formatCount } from '../core/format.js';
import { formatSiBytes } from '../core/streamChart.js';
import {
  COMPARE_COLUMNS,
  OBJECTIVE_COLORS,
  OBJECTIVE_LABELS,
  ROUTE_OBJECTIVES,
  VEHICLE_BANDS,
  compareRows,
  cssHex,
  describePick,
  formatFigure,
  type RoutePick,
} from '../core/routes.js';
import type { Route, RouteObjective, CellKind, VisibilityPublic } from '../core/types.js';
import { choice, el, replaceChildren } from './dom.js';

/** What a click on the map does in the Routes section. */
export type RouteClickMode = 'off' | 'start' | 'goal' | 'see' | 'visibility';
export const ROUTE_CLICK_MODES: readonly (readonly [RouteClickMode, string])[] = Object.freeze([
  ['off', 'nothing'],
  ['start', 'sets the start'],
  ['goal', 'sets the goal'],
  ['see', 'sets a point the goal must see'],
  ['visibility', 'shows the cells that see it'],
] as const);

export interface RoutesHandlers {
  onClickMode: (mode: RouteClickMode) => void;
  onBand: (band: CellKind, liftM: number) => void;
  onPlan: (objective: RouteObjective) => void;
  onCompare: () => void;
  onShow: (objective: RouteObjective) => void;
  onClear: () => void;
}

export interface RoutesView {
  clickMode: RouteClickMode;
  start: RoutePick | null;
  goal: RoutePick | null;
  planning: boolean;
  error: string | null;
  routes: readonly Route[];
  shown: RouteObjective | null;
  visibility: VisibilityPublic | null;
  visibilityLoading: boolean;
}

function row(key: string, label: string, text: string, value: string | number): HTMLElement {
  return el('div', { class: 'info-row', 'data-key': key, 'data-value': value }, el('dt', { text: label }), el('dd', { text }));
}

/**
 * The Routes section of the mission panel: a start and a goal picked on the map (or an event to
 * see, from the ops dashboard), the vehicle (band, height above the clicked surface, speed,
 * clearance), the objective; "Plan route" plans one, "Compare all" the four objectives, shown side
 * by side (length, duration, bytes, worst localizability, least clearance); the route shown has its
 * stream plan's figures. The visibility click mode paints the cells that see a clicked point.
 */
export class RoutesPanel {
  readonly root: HTMLElement;
  readonly speed: HTMLInputElement;
  readonly clearance: HTMLInputElement;
  readonly lift: HTMLInputElement;
  private readonly click: HTMLSelectElement;
  private readonly band: HTMLSelectElement;
  private readonly objective: HTMLSelectElement;
  private readonly startLine: HTMLElement;
  private readonly goalLine: HTMLElement;
  private readonly plan: HTMLButtonElement;
  private readonly compare: HTMLButtonElement;
  private readonly clear: HTMLButtonElement;
  private readonly error: HTMLElement;
  private readonly figures: HTMLElement;
  private readonly table: HTMLTableElement;
  private readonly tableBody: HTMLTableSectionElement;
  private readonly visInfo: HTMLElement;
  private shownKey: unknown = null;

  constructor(handlers: RoutesHandlers, initial: { band: CellKind; liftM: number; speedMps: number; clearanceM: number; objective: RouteObjective }) {
    this.click = choice({ id: 'routes-click', title: 'What a click on the map does' }, ROUTE_CLICK_MODES, 'off', (m) => handlers.onClickMode(m));
    this.band = choice({ id: 'routes-band', title: 'The cells the vehicle may use' }, VEHICLE_BANDS.map((b) => [b, b === 'ground' ? 'ground band' : 'aerial (every cell)'] as const), initial.band, (b) =>
      handlers.onBand(b, Number(this.lift.value)),
    );
    this.lift = el('input', { id: 'routes-lift', type: 'number', min: 0, step: 0.5, value: initial.liftM, title: 'Height above the clicked surface of a start or goal point' });
    this.speed = el('input', { id: 'routes-speed', type: 'number', min: 0.1, step: 0.5, value: initial.speedMps });
    this.clearance = el('input', { id: 'routes-clearance', type: 'number', min: 0, step: 0.25, value: initial.clearanceM });
    this.objective = choice({ id: 'routes-objective' }, ROUTE_OBJECTIVES.map((o) => [o, OBJECTIVE_LABELS[o]] as const), initial.objective, () => undefined);
    this.startLine = el('p', { id: 'routes-start', class: 'muted small' });
    this.goalLine = el('p', { id: 'routes-goal', class: 'muted small' });
    this.plan = el('button', { id: 'routes-plan', type: 'button', text: 'Plan route' });
    this.plan.addEventListener('click', () => handlers.onPlan(this.objective.value as RouteObjective));
    this.compare = el('button', { id: 'routes-compare', type: 'button', text: 'Compare all' });
    this.compare.addEventListener('click', () => handlers.onCompare());
    this.clear = el('button', { id: 'routes-clear', type: 'button', text: 'Clear' });
    this.clear.addEventListener('click', () => handlers.onClear());
    this.error = el('p', { id: 'routes-error', class: 'error small', hidden: true });
    this.figures = el('dl', { id: 'routes-figures', class: 'info', hidden: true });
    this.tableBody = el('tbody', {});
    this.table = el(
      'table',
      { id: 'routes-compare-table', class: 'compare-table', hidden: true },
      el('thead', {}, el('tr', {}, el('th', { text: 'Objective' }), ...COMPARE_COLUMNS.map((c) => el('th', { text: c.label })))),
      this.tableBody,
    );
    this.tableBody.addEventListener('click', (ev) => {
      const tr = (ev.target as HTMLElement).closest('tr[data-objective]') as HTMLTableRowElement | null;
      if (tr) handlers.onShow(tr.dataset.objective as RouteObjective);
    });
    this.visInfo = el('p', { id: 'routes-visibility', class: 'muted small', hidden: true });
    this.root = el(
      'div',
      { id: 'routes-section', class: 'view-controls' },
      el('h3', { text: 'Routes' }),
      el('div', { class: 'control-line' }, el('label', { text: 'a click on the map ' }), this.click),
      this.startLine,
      this.goalLine,
      el('div', { class: 'control-line' }, el('label', { text: 'vehicle ' }), this.band),
      el('div', { class: 'control-line' }, el('label', { text: 'points ' }), this.lift, ' m above the surface'),
      el('div', { class: 'control-line' }, el('label', { text: 'speed ' }), this.speed, ' m/s'),
      el('div', { class: 'control-line' }, el('label', { text: 'clearance ' }), this.clearance, ' m'),
      el('div', { class: 'control-line' }, el('label', { text: 'objective ' }), this.objective),
      el('div', { class: 'control-line' }, this.plan, this.compare, this.clear),
      this.error,
      this.table,
      this.figures,
      this.visInfo,
    );
  }

  /** The band changed: the lift input shows the new default. */
  setLift(liftM: number): void {
    this.lift.value = String(liftM);
  }

  render(v: RoutesView): void {
    this.click.value = v.clickMode;
    this.root.dataset.click = v.clickMode;
    this.startLine.textContent = `Start: ${describePick(v.start)}`;
    this.startLine.dataset.set = String(v.start !== null);
    this.goalLine.textContent = `Goal: ${describePick(v.goal)}`;
    this.goalLine.dataset.set = String(v.goal !== null);
    const ready = v.start !== null && v.goal !== null && !v.planning;
    this.plan.disabled = !ready;
    this.compare.disabled = !ready;
    this.plan.textContent = v.planning ? 'Planning…' : 'Plan route';
    this.root.dataset.planning = String(v.planning);
    this.error.hidden = v.error === null;
    this.error.textContent = v.error ?? '';
    const key = [v.routes, v.shown];
    if (v.routes !== (this.shownKey as unknown[] | null)?.[0] || v.shown !== (this.shownKey as unknown[] | null)?.[1]) {
      this.shownKey = key;
      this.renderTable(v.routes, v.shown);
      this.renderFigures(v.routes.find((r) => r.objective === v.shown) ?? null);
    }
    this.root.dataset.routes = String(v.routes.length);
    this.visInfo.hidden = v.visibility === null && !v.visibilityLoading;
    this.visInfo.dataset.cells = String(v.visibility?.cells.length ?? 0);
    this.visInfo.textContent = v.visibilityLoading
      ? 'Finding the cells that see the point…'
      : v.visibility
        ? `${formatCount(v.visibility.cells.length)} cell${v.visibility.cells.length === 1 ? '' : 's'} see the point, outlined in the colour of the L(φ,d) they see it at.`
        : '';
  }

  private renderTable(routes: readonly Route[], shown: RouteObjective | null): void {
    this.table.hidden = routes.length < 2;
    const rows = compareRows(routes);
    replaceChildren(
      this.tableBody,
      ...rows.map((r) =>
        el(
          'tr',
          { 'data-objective': r.objective, class: r.objective === shown ? 'selected' : undefined, title: 'Show this route' },
          el('td', {}, el('span', { class: 'class-chip', style: `background:${cssHex(OBJECTIVE_COLORS[r.objective])}` }), r.objective),
          ...COMPARE_COLUMNS.map((c) =>
            el('td', { 'data-key': c.key, 'data-value': r.values[c.key] ?? '', class: r.best.includes(c.key) ? 'best' : undefined, text: formatFigure(c.key, r.values[c.key]) }),
          ),
        ),
      ),
    );
  }

  private renderFigures(route: Route | null): void {
    this.figures.hidden = route === null;
    this.figures.dataset.objective = route?.objective ?? '';
    if (!route) {
      replaceChildren(this.figures);
      return;
    }
    const f = route.figures;
    const s = route.stream;
    replaceChildren(
      this.figures,
      row('objective', 'Route', route.objective, route.objective),
      row('cells', 'Cells', formatCount(route.cells.length), route.cells.length),
      row('length_m', 'Length', formatFigure('length_m', route.length_m), route.length_m),
      row('duration_s', 'Duration', formatFigure('duration_s', route.duration_s), route.duration_s),
      row('worst_lambda_min', 'Worst λmin', formatFigure('worst_lambda_min', f.worst_lambda_min), f.worst_lambda_min),
      row('least_clearance_m', 'Least clearance', formatFigure('least_clearance_m', f.least_clearance_m ?? null), f.least_clearance_m ?? ''),
      row('initial_bytes', 'Initial download', `${formatSiBytes(s.initial_bytes)} (${formatCount(s.initial_bytes)} B)`, s.initial_bytes),
      row('total_bytes', 'Streamed in total', `${formatSiBytes(s.total_bytes)} (${formatCount(s.total_bytes)} B)`, s.total_bytes),
      row('transitions', 'Transitions', formatCount(s.transitions.length), s.transitions.length),
      row('mean_kBps', 'Mean bandwidth', `${(s.mean_bandwidth_bps / 1000).toFixed(2)} kB/s`, s.mean_bandwidth_bps / 1000),
      ...(route.vantage
        ? [row('vantage', 'Sees the point from', `cell ${route.vantage.cell}, ${route.vantage.distance_m.toFixed(1)} m, ${route.vantage.samples} of 27 samples`, route.vantage.cell)]
        : []),
    );
  }
}
