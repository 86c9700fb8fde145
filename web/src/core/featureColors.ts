/**
 * Categorical colours of a map's planar features: a feature keeps its colour at every LOD and in
 * every tile, because the colour depends on its id alone. Non-planar (residual) pieces are grey.
 */

/** Feature id of the non-planar (residual) pieces in a tile's glTF node extras. */
export const RESIDUAL_FEATURE = -1;

/**
 * Twelve saturated, mutually distinct colours (sRGB) after Trubetskoy's "20 simple distinct
 * colours", its teal made purer, without the greys and pastels (they would pass for the grey of
 * non-planar pieces or the white of the highlight), the olive (too near the brown) and the navy
 * (it vanishes on the dark background).
 */
export const FEATURE_PALETTE: readonly number[] = Object.freeze([
  0xe6194b, 0x3cb44b, 0xffe119, 0x4363d8, 0xf58231, 0x911eb4, 0x42d4f4, 0xf032e6,
  0xbfef45, 0x008080, 0x9a6324, 0x800000,
]);

/** The non-planar pieces (sRGB): a neutral grey, unlike every palette colour. */
export const RESIDUAL_COLOR = 0x8c8c8c;

/** True for the feature id of non-planar pieces (and any id that is not a plane's). */
export function isResidualFeature(feature: number): boolean {
  return !Number.isInteger(feature) || feature < 0;
}

/** The sRGB colour (0xRRGGBB) of a feature id: the palette entry `id mod 12`, grey for residual pieces. */
export function featureColor(feature: number): number {
  if (isResidualFeature(feature)) return RESIDUAL_COLOR;
  return FEATURE_PALETTE[feature % FEATURE_PALETTE.length];
}
