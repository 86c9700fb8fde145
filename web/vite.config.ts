import { cpSync, createReadStream, existsSync, statSync } from 'node:fs';
import { extname, join, normalize, resolve, sep } from 'node:path';
import { defineConfig, type Plugin } from 'vite';

/** Where the globe page finds CesiumJS's workers, assets, third-party wasm and widget CSS. */
export const CESIUM_BASE_PATH = '/cesium/';
const CESIUM_BUILD = resolve(import.meta.dirname, 'node_modules/cesium/Build/Cesium');
const CESIUM_DIRS = ['Workers', 'ThirdParty', 'Assets', 'Widgets'];
const TYPES: Record<string, string> = {
  '.js': 'text/javascript', '.json': 'application/json', '.wasm': 'application/wasm', '.css': 'text/css',
  '.png': 'image/png', '.jpg': 'image/jpeg', '.svg': 'image/svg+xml', '.ktx2': 'image/ktx2',
};

/**
 * CesiumJS loads its web workers and assets at run time from CESIUM_BASE_URL: copy them into the
 * globe build (dist/cesium/), and serve them from node_modules in the dev server.
 */
function cesiumStatic(copy: boolean): Plugin {
  let outDir = 'dist';
  return {
    name: 'navtiles-cesium-static',
    configResolved(config) {
      outDir = resolve(config.root, config.build.outDir);
    },
    configureServer(server) {
      server.middlewares.use(CESIUM_BASE_PATH, (req, res, next) => {
        const rel = normalize(decodeURIComponent((req.url ?? '/').split('?')[0])).replace(/^([/\\])+/, '');
        const file = join(CESIUM_BUILD, rel);
        if (!file.startsWith(CESIUM_BUILD + sep) || !existsSync(file) || !statSync(file).isFile()) return next();
        res.setHeader('Content-Type', TYPES[extname(file)] ?? 'application/octet-stream');
        createReadStream(file).pipe(res);
      });
    },
    closeBundle() {
      if (!copy) return;
      for (const dir of CESIUM_DIRS) {
        cpSync(join(CESIUM_BUILD, dir), join(outDir, CESIUM_BASE_PATH, dir), { recursive: true });
      }
    },
  };
}

// Two builds into dist/: `vite build` the viewer (index.html, served at `/`, bundles under `/assets/`),
// then `vite build --mode globe` the globe page (globe.html) with CesiumJS and its static files. CesiumJS
// is imported only by the globe page, and the viewer's bundles come out exactly as without it.
export default defineConfig(({ mode }) => {
  const globe = mode === 'globe';
  return {
    base: '/',
    plugins: [cesiumStatic(globe)],
    build: {
      outDir: 'dist',
      emptyOutDir: !globe,
      // three.js + 3d-tiles-renderer form one lazily loaded chunk of about 780 kB; the globe page's
      // bundle (CesiumJS's engine) about 3.9 MB.
      chunkSizeWarningLimit: globe ? 4500 : 900,
      ...(globe ? { rollupOptions: { input: { globe: resolve(import.meta.dirname, 'globe.html') } } } : {}),
    },
    server: {
      proxy: {
        '/api': 'http://127.0.0.1:8000',
        '/tiles': 'http://127.0.0.1:8000',
      },
    },
  };
});
