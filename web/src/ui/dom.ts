/** Tiny DOM helpers: the UI builds its panels from plain elements, no framework. */

type Child = Node | string | null | undefined | false;

export function el<K extends keyof HTMLElementTagNameMap>(
  tag: K,
  attrs: Record<string, string | number | boolean | undefined> = {},
  ...children: Child[]
): HTMLElementTagNameMap[K] {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === false) continue;
    if (k === 'class') node.className = String(v);
    else if (k === 'text') node.textContent = String(v);
    else node.setAttribute(k, v === true ? '' : String(v));
  }
  for (const c of children) {
    if (c === null || c === undefined || c === false) continue;
    node.append(c);
  }
  return node;
}

/** Replace all children of `parent`. */
export function replaceChildren(parent: Element, ...children: Child[]): void {
  parent.replaceChildren(...children.filter((c): c is Node | string => c !== null && c !== undefined && c !== false));
}

/**
 * A `<select>` of `[value, text]` options showing `initial`; on change, `onChange` gets the chosen
 * value (always one of the options' values, so no cast is needed).
 */
export function choice<T extends string>(
  attrs: Record<string, string | number | boolean | undefined>,
  options: readonly (readonly [T, string])[],
  initial: T,
  onChange: (value: T) => void,
): HTMLSelectElement {
  const select = el('select', attrs, ...options.map(([value, text]) => el('option', { value, text })));
  select.value = initial;
  select.addEventListener('change', () => {
    const chosen = options.find(([value]) => value === select.value);
    if (chosen) onChange(chosen[0]);
  });
  return select;
}
