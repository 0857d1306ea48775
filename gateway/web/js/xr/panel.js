// The video inside the headset: the page's <video> (the worker's live H.264 over WebRTC) uploaded as
// a WebGL texture every XR frame and drawn on a quad in front of the operator, once per view (eye).
// Shell only: where the panel goes and its matrix are js/xr/anchor.js (pure). Works on WebGL 1 and 2
// (GLSL ES 1.0 shaders), which is what an XRWebGLLayer may get.
import { panelMatrix, panelPlacement, panelSize } from "./anchor.js";

const VERTEX = `
attribute vec2 a_pos;
uniform mat4 u_proj, u_view, u_model;
varying vec2 v_uv;
void main() {
  v_uv = vec2(a_pos.x + 0.5, 0.5 - a_pos.y);
  gl_Position = u_proj * u_view * u_model * vec4(a_pos, 0.0, 1.0);
}`;

const FRAGMENT = `
precision mediump float;
uniform sampler2D u_tex;
uniform float u_ready;
varying vec2 v_uv;
void main() {
  // before the first frame: a dim grey card, so the operator sees where the video will be
  gl_FragColor = u_ready > 0.5 ? texture2D(u_tex, v_uv) : vec4(0.18, 0.2, 0.24, 1.0);
}`;

function compile(gl, type, source) {
  const s = gl.createShader(type);
  gl.shaderSource(s, source);
  gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(`panel shader: ${gl.getShaderInfoLog(s)}`);
  return s;
}

export class VideoPanel {
  constructor(gl, video, { width = 1.0, distance = 1.3 } = {}) {
    this.gl = gl;
    this.video = video;
    this.width = width;
    this.distance = distance;
    this.placement = null; // set by place(): until then nothing is drawn
    this.frames = 0; // video frames uploaded (for the HUD and tests)
    const prog = gl.createProgram();
    gl.attachShader(prog, compile(gl, gl.VERTEX_SHADER, VERTEX));
    gl.attachShader(prog, compile(gl, gl.FRAGMENT_SHADER, FRAGMENT));
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(`panel program: ${gl.getProgramInfoLog(prog)}`);
    this.prog = prog;
    this.loc = Object.fromEntries(["u_proj", "u_view", "u_model", "u_tex", "u_ready"].map((n) => [n, gl.getUniformLocation(prog, n)]));
    this.aPos = gl.getAttribLocation(prog, "a_pos");
    this.quad = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, this.quad);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-0.5, -0.5, 0.5, -0.5, -0.5, 0.5, 0.5, 0.5]), gl.STATIC_DRAW);
    this.tex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, this.tex);
    // video sizes are not powers of two: no mipmaps, clamped edges (WebGL 1 allows nothing else)
    for (const [k, v] of [[gl.TEXTURE_MIN_FILTER, gl.LINEAR], [gl.TEXTURE_MAG_FILTER, gl.LINEAR],
      [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE]]) gl.texParameteri(gl.TEXTURE_2D, k, v);
    this.ready = false;
  }

  // Puts the panel in front of the viewer (an XRRigidTransform or {position, orientation}).
  place(viewerTransform) {
    this.placement = panelPlacement(viewerTransform, { distance: this.distance });
  }

  _upload() {
    const v = this.video;
    if (!v || v.readyState < 2 || !v.videoWidth) return; // HAVE_CURRENT_DATA: a picture to show
    const gl = this.gl;
    gl.bindTexture(gl.TEXTURE_2D, this.tex);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB, gl.RGB, gl.UNSIGNED_BYTE, v);
    this.ready = true;
    this.frames += 1;
  }

  // Draws into the layer's framebuffer (bound by the caller) for each view of the viewer pose.
  draw(viewerPose, layer) {
    if (!this.placement || !viewerPose) return;
    const gl = this.gl;
    this._upload();
    const { width, height } = panelSize(this.video?.videoWidth, this.video?.videoHeight, this.width);
    gl.useProgram(this.prog);
    gl.enable(gl.DEPTH_TEST);
    gl.bindBuffer(gl.ARRAY_BUFFER, this.quad);
    gl.enableVertexAttribArray(this.aPos);
    gl.vertexAttribPointer(this.aPos, 2, gl.FLOAT, false, 0, 0);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, this.tex);
    gl.uniform1i(this.loc.u_tex, 0);
    gl.uniform1f(this.loc.u_ready, this.ready ? 1 : 0);
    gl.uniformMatrix4fv(this.loc.u_model, false, panelMatrix(this.placement, width, height));
    for (const view of viewerPose.views) {
      const vp = layer.getViewport(view);
      if (!vp || !vp.width) continue;
      gl.viewport(vp.x, vp.y, vp.width, vp.height);
      gl.uniformMatrix4fv(this.loc.u_proj, false, view.projectionMatrix);
      gl.uniformMatrix4fv(this.loc.u_view, false, view.transform.inverse.matrix);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    }
  }
}
