import { CELL_GRAPH_COLOR, CELL_KIND_COLORS, type CellKindFilter } from '../core/cells.js';
import { formatCount } from '../core/format.js';
import type { CellKind } from '../core/types.js';
import { choice, el, replaceChildren } from './dom.js';

/** What a click on the 3D view does while the map has cells. */
export type CellPickMode = 'box' | 'surface' | 'feature';
/** How the faces outside a selected cell's PVS are drawn. */
export type PvsRestMode = 'dim' | 'hide';

export interface CellsPanelHandlers {
  onBoxes: (visible: boolean) => void;
  onKind: (filter: CellKindFilter) => void;
  onGraph: (visible: boolean) => void;
  onPickMode: (mode: CellPickMode) => void;
  onRestMode: (mode: PvsRestMode) => void;
  /** The user asked for a cell by id (the text typed). */
  onCellId: (text: string) => void;
}

export interface CellsPanelInitial {
  boxes: boolean;
  kind: CellKindFilter;
  graph: boolean;
  pickMode: CellPickMode;
  restMode: PvsRestMode;
}

/** The state the panel shows. */
export type CellsPanelState =
  | { kind: 'none' }
  | { kind: 'building'; text: string }
  | { kind: 'unavailable'; text: string }
  | { kind: 'loading' }
  | { kind: 'error'; text: string }
  | { kind: 'ready'; total: number; byKind: Record<CellKind, number>; boxes: number; segments: number };

function swatch(color: number): HTMLElement {
  return el('span', { class: 'swatch pin', style: `background:#${color.toString(16).padStart(6, '0')}` });
}

/**
 * The side panel's navigation cells: their counts by kind, the box and neighbour-graph toggles, the
 * kind filter, what a click does, a cell id to show, and how the rest of the map looks beside a
 * selected cell's PVS.
 */
export class CellsPanel {
  readonly root: HTMLElement;
  private readonly status: HTMLElement;
  private readonly controls: HTMLElement;
  private readonly stats: HTMLElement;
  private readonly idInput: HTMLInputElement;
  private readonly idError: HTMLElement;

  constructor(handlers: CellsPanelHandlers, initial: CellsPanelInitial) {
    this.status = el('p', { id: 'cells-status', class: 'muted small' });
    const boxes = el('input', { id: 'cells-boxes', type: 'checkbox', checked: initial.boxes });
    boxes.addEventListener('change', () => handlers.onBoxes(boxes.checked));
    const kind = choice<CellKindFilter>(
      { id: 'cells-kind', title: 'Which cells are drawn' },
      [['both', 'ground and aerial'], ['ground', 'ground only'], ['aerial', 'aerial only']],
      initial.kind,
      (v) => handlers.onKind(v),
    );
    const graph = el('input', { id: 'cells-graph', type: 'checkbox', checked: initial.graph });
    graph.addEventListener('change', () => handlers.onGraph(graph.checked));
    const pick = choice<CellPickMode>(
      { id: 'cell-pick', title: 'What a click on the view selects' },
      [
        ['box', 'click: a cell box (while boxes are drawn)'],
        ['surface', 'click: the cell in front of a surface'],
        ['feature', 'click: a plane'],
      ],
      initial.pickMode,
      (v) => handlers.onPickMode(v),
    );
    const rest = choice<PvsRestMode>(
      { id: 'pvs-rest', title: 'How the faces outside the selected cell’s PVS are drawn' },
      [['dim', 'outside the PVS: dimmed'], ['hide', 'outside the PVS: hidden']],
      initial.restMode,
      (v) => handlers.onRestMode(v),
    );
    this.idInput = el('input', { id: 'cell-id', type: 'text', inputmode: 'numeric', placeholder: 'cell id', size: 8 });
    const go = el('button', { id: 'cell-go', type: 'button', text: 'Show cell' });
    const submit = (): void => handlers.onCellId(this.idInput.value);
    go.addEventListener('click', submit);
    this.idInput.addEventListener('keydown', (ev) => {
      if (ev.key === 'Enter') submit();
    });
    this.idError = el('p', { id: 'cell-id-error', class: 'error small', hidden: true });
    this.stats = el('dl', { id: 'cells-stats', class: 'info' });
    this.controls = el(
      'div',
      { class: 'view-controls', hidden: true },
      el('div', { class: 'control-line' }, el('label', { class: 'check' }, boxes, ' boxes'), kind),
      el('label', { class: 'check' }, graph, ' neighbour graph ', swatch(CELL_GRAPH_COLOR)),
      pick,
      el('div', { class: 'control-line' }, this.idInput, go),
      this.idError,
      rest,
    );
    this.root = el(
      'section',
      { id: 'cells-panel', class: 'panel', hidden: true },
      el('h2', { text: 'Navigation cells' }),
      this.status,
      this.controls,
      this.stats,
    );
  }

  render(s: CellsPanelState): void {
    this.root.hidden = s.kind === 'none';
    this.root.dataset.state = s.kind;
    this.controls.hidden = s.kind !== 'ready';
    this.stats.hidden = s.kind !== 'ready';
    if (s.kind === 'ready') {
      replaceChildren(
        this.status,
        `${formatCount(s.total)} cells: `,
        swatch(CELL_KIND_COLORS.ground),
        ` ${formatCount(s.byKind.ground)} ground · `,
        swatch(CELL_KIND_COLORS.aerial),
        ` ${formatCount(s.byKind.aerial)} aerial`,
      );
      replaceChildren(
        this.stats,
        el('div', { class: 'info-row', 'data-key': 'boxes_drawn', 'data-value': s.boxes }, el('dt', { text: 'Boxes drawn' }), el('dd', { text: formatCount(s.boxes) })),
        el('div', { class: 'info-row', 'data-key': 'segments_drawn', 'data-value': s.segments }, el('dt', { text: 'Graph edges drawn' }), el('dd', { text: formatCount(s.segments) })),
      );
      return;
    }
    this.status.textContent =
      s.kind === 'loading' ? 'Loading the cells…' : s.kind === 'building' || s.kind === 'unavailable' || s.kind === 'error' ? s.text : '';
    this.status.classList.toggle('error', s.kind === 'error');
  }

  /** Show why a typed cell id was not taken (null: clear). */
  setIdError(message: string | null): void {
    this.idError.hidden = message === null;
    this.idError.textContent = message ?? '';
  }
}
