import type { Identity, MapPublic } from './types.js';

/** Which screen the viewer shows: the login form, the map list alone, or a map's tiles. */
export type ViewState = 'login' | 'maps' | 'viewing';

/** The side panel's tab: the maps (list, upload, map info) or the ops dashboard (events, sensors). */
export type Tab = 'maps' | 'ops';

/** The tab a location's fragment asks for (`#ops`), else the maps. */
export function tabFromHash(hash: string): Tab {
  return hash.replace(/^#/, '').toLowerCase() === 'ops' ? 'ops' : 'maps';
}

/** Whether a role may open the ops dashboard (it reads events and sensors: admin and operator). */
export function canUseOps(identity: Identity | null): boolean {
  return identity !== null && (identity.role === 'admin' || identity.role === 'operator');
}

export interface AppState {
  view: ViewState;
  identity: Identity | null;
  loginError: string | null;
  maps: MapPublic[];
  mapsError: string | null;
  selectedMapId: string | null;
  /** True once the user clicked a map: then the viewer stops picking the first ready map itself. */
  userSelected: boolean;
  /** The map the last successful upload created, highlighted in the list. */
  uploadedMapId: string | null;
  tab: Tab;
}

export function initialState(): AppState {
  return {
    view: 'login',
    identity: null,
    loginError: null,
    maps: [],
    mapsError: null,
    selectedMapId: null,
    userSelected: false,
    uploadedMapId: null,
    tab: 'maps',
  };
}

/**
 * The map to show after the list changed.
 * Keeps the current choice while that map still exists; without a choice by the user
 * (or when the chosen map vanished) it takes the first ready map.
 *
 * @returns the id to show, or null when no map can be shown.
 */
export function chooseMap(
  maps: readonly MapPublic[],
  selectedMapId: string | null,
  userSelected: boolean,
): { selectedMapId: string | null; userSelected: boolean } {
  const current = selectedMapId === null ? undefined : maps.find((m) => m.id === selectedMapId);
  if (current && (userSelected || current.state === 'ready')) {
    return { selectedMapId: current.id, userSelected };
  }
  const firstReady = maps.find((m) => m.state === 'ready' && m.tileset_url !== null);
  return { selectedMapId: firstReady ? firstReady.id : null, userSelected: false };
}

/** True when the map has a tileset the viewer can draw. */
export function isViewable(map: MapPublic | undefined | null): map is MapPublic & { tileset_url: string } {
  return !!map && map.state === 'ready' && typeof map.tileset_url === 'string' && map.tileset_url.length > 0;
}

/** The view that goes with a login and a selection. */
export function viewFor(identity: Identity | null, selected: MapPublic | undefined | null): ViewState {
  if (!identity) return 'login';
  return isViewable(selected) ? 'viewing' : 'maps';
}
