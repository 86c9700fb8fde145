export { MapTiles, type ColorMode, type MapTilesOptions } from './MapTiles.js';
export { OpsLayer, type EventMarkerInput, type HeatInput, type SensorMarkerInput } from './OpsLayer.js';
export { Viewer, BACKGROUND, type RenderInfo } from './Viewer.js';
