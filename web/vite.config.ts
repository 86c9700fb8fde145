import { defineConfig } from 'vite';

// The server serves dist/index.html at `/` and the bundles under `/assets/`.
export default defineConfig({
  base: '/',
  build: {
    outDir: 'dist',
    emptyOutDir: true,
    // three.js + 3d-tiles-renderer form one lazily loaded chunk of about 780 kB.
    chunkSizeWarningLimit: 900,
  },
  server: {
    proxy: {
      '/api': 'http://127.0.0.1:8000',
      '/tiles': 'http://127.0.0.1:8000',
    },
  },
});
