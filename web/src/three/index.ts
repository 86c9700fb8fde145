export { MapTiles, type ColorMode, type MapTilesOptions } from './MapTiles.js';
export { Viewer, BACKGROUND, type RenderInfo } from './Viewer.js';
