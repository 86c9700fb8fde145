import './style.css';
import { App } from './App.js';
import type { DebugView } from './DebugView.js';

declare global {
  interface Window {
    readonly navtiles: DebugView;
  }
}

const root = document.getElementById('app');
if (!root) throw new Error('index.html has no #app element');
const app = new App(root);
Object.defineProperty(window, 'navtiles', { value: app.debugView(), writable: false, configurable: false });
app.start();
