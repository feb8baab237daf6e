"""``GET /dashboard``: the fleet dashboard, one self-contained page served by the app (no build step).

It asks for a viewer key (kept in the browser's session storage, sent as ``X-API-Key`` and as the
WebSocket's first message — never in a URL), draws the chosen venue (LEDs with their beacons, the path
graph), every device live from ``WS /v1/ws`` (position, heading, trail, the 95 % accuracy circle), a
device list with the age of each device's last update, and plans a route (``POST /routes``) from the
selected device to a clicked point. Devices already active when it opens come from ``GET /devices``.
"""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import HTMLResponse

router = APIRouter(include_in_schema=False)

PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>VLP fleet dashboard</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
 body{font:14px system-ui,sans-serif;margin:0;display:flex;height:100vh}
 #side{width:300px;padding:10px;border-right:1px solid #ccc;overflow:auto}
 #main{flex:1;position:relative} canvas{width:100%;height:100%;display:block;background:#fafafa}
 table{width:100%;border-collapse:collapse} td{padding:2px 4px;border-bottom:1px solid #eee}
 tr.sel{background:#e6f0ff} .muted{color:#888} #status{margin:6px 0}
</style></head><body>
<div id="side">
 <h3>VLP fleet</h3>
 <div><input id="key" type="password" placeholder="viewer API key" style="width:100%"></div>
 <div><select id="venue" style="width:100%;margin-top:6px"></select></div>
 <div id="status" class="muted">enter a viewer key</div>
 <table id="devices"><thead><tr><th>device</th><th>last seen</th><th>±95 %</th></tr></thead><tbody></tbody></table>
 <p class="muted">Click a device, then click the map to plan a route to that point.</p>
 <div id="route" class="muted"></div>
</div>
<div id="main"><canvas id="map"></canvas></div>
<script>
const $=s=>document.querySelector(s); const state={venue:null,leds:[],paths:null,devices:Object.create(null),selected:null,route:null,ws:null};
const keyInput=$('#key'); keyInput.value=sessionStorage.getItem('vlpKey')||'';
function hdr(){return {'X-API-Key':keyInput.value,'Content-Type':'application/json'}}
async function api(path,opts={}){const r=await fetch('/v1'+path,{...opts,headers:hdr()});if(!r.ok)throw new Error((await r.json()).detail||r.status);return r.json()}
let loadedKey=null,loadGen=0,pickGen=0;
// each load/pick has a generation: a slower, older answer never overwrites a newer choice
async function loadVenues(){if(keyInput.value===loadedKey)return;const gen=++loadGen;loadedKey=keyInput.value;sessionStorage.setItem('vlpKey',keyInput.value);
 try{const v=await api('/venues');if(gen!==loadGen)return;const sel=$('#venue'),keep=sel.value;sel.innerHTML='';
  for(const x of v.items){const o=document.createElement('option');o.value=x.id;o.textContent=x.name;sel.appendChild(o)}
  if(v.items.some(x=>String(x.id)===keep))sel.value=keep;
  await pickVenue()}catch(e){if(gen===loadGen){loadedKey=null;$('#status').textContent='error: '+e.message}}}
async function pickVenue(){const gen=++pickGen,id=+$('#venue').value;
 const venue=await api('/venues/'+id);if(gen!==pickGen)return;
 const leds=(await api('/venues/'+id+'/leds')).leds;if(gen!==pickGen)return;
 let paths=null;try{paths=await api('/venues/'+id+'/paths')}catch(e){paths=null}if(gen!==pickGen)return;
 const listed=(await api('/venues/'+id+'/devices')).devices;if(gen!==pickGen)return;
 state.venue=venue;state.leds=leds;state.paths=paths;state.devices=Object.create(null);state.route=null;state.selected=null;
 for(const d of listed){state.devices[d.device_id]={last:d.last,trail:d.trail.map(t=>t.position&&t.position.coordinates).filter(Boolean)}}
 connect(id);draw();renderList()}
function connect(id){if(state.ws)state.ws.close();const ws=new WebSocket((location.protocol==='https:'?'wss://':'ws://')+location.host+'/v1/ws');state.ws=ws;
 ws.onopen=()=>{ws.send(JSON.stringify({event:'auth',api_key:keyInput.value}));ws.send(JSON.stringify({event:'subscribe',topic:'location_updates',params:{venue_id:id}}))};
 ws.onmessage=e=>{if(state.ws!==ws)return;const m=JSON.parse(e.data);if(m.event==='subscribed'){$('#status').textContent='live: '+state.venue.name}
  if(m.event!=='message')return;for(const loc of m.payload){const d=state.devices[loc.provider_id]||(state.devices[loc.provider_id]={trail:[]});
   d.last=loc;if(loc.position){d.trail.push(loc.position.coordinates);if(d.trail.length>200)d.trail.shift()}}draw();renderList()};
 ws.onclose=e=>{if(state.ws!==ws)return;$('#status').textContent='disconnected ('+e.code+(e.reason?': '+e.reason:'')+')'}}
function scale(){const c=$('#map'),v=state.venue;const w=c.clientWidth,h=c.clientHeight;c.width=w;c.height=h;
 const s=Math.min((w-40)/v.size_x_m,(h-40)/v.size_y_m);return {c,s,X:x=>20+x*s,Y:y=>h-20-y*s,inv:(px,py)=>[(px-20)/s,(h-20-py)/s]}}
function draw(){if(!state.venue)return;const {c,s,X,Y}=scale(),g=c.getContext('2d'),v=state.venue;
 g.strokeStyle='#333';g.strokeRect(X(0),Y(v.size_y_m),v.size_x_m*s,v.size_y_m*s);
 if(state.paths&&state.paths.nodes){const pos={};for(const n of state.paths.nodes)pos[n.key]=n;g.strokeStyle='#bbb';
  for(const e of state.paths.edges){const a=pos[e.from_key],b=pos[e.to_key];if(a&&b){g.beginPath();g.moveTo(X(a.x_m),Y(a.y_m));g.lineTo(X(b.x_m),Y(b.y_m));g.stroke()}}}
 for(const l of state.leds){g.fillStyle='#f5b800';g.beginPath();g.arc(X(l.x_m),Y(l.y_m),5,0,7);g.fill();g.fillStyle='#555';
  g.fillText(l.beacon?l.beacon.scheme[0]+l.beacon.value:'pd',X(l.x_m)+7,Y(l.y_m)-7)}
 if(state.route){g.strokeStyle='#0a7';g.lineWidth=3;g.beginPath();state.route.forEach((p,i)=>i?g.lineTo(X(p[0]),Y(p[1])):g.moveTo(X(p[0]),Y(p[1])));g.stroke();g.lineWidth=1}
 for(const [id,d] of Object.entries(state.devices)){const sel=id===state.selected;g.strokeStyle=sel?'#06f':'#58a';g.beginPath();
  d.trail.forEach((p,i)=>i?g.lineTo(X(p[0]),Y(p[1])):g.moveTo(X(p[0]),Y(p[1])));g.stroke();
  const loc=d.last;if(!loc||!loc.position)continue;const [x,y]=loc.position.coordinates;
  if(loc.accuracy){g.fillStyle='rgba(0,100,255,0.12)';g.beginPath();g.arc(X(x),Y(y),loc.accuracy*s,0,7);g.fill()}
  g.fillStyle=sel?'#06f':'#246';g.beginPath();g.arc(X(x),Y(y),6,0,7);g.fill();
  const h=(loc.course??loc.properties.heading_deg);if(h!=null){const r=h*Math.PI/180;g.beginPath();g.moveTo(X(x),Y(y));g.lineTo(X(x)+14*Math.sin(r),Y(y)-14*Math.cos(r));g.stroke()}
  g.fillText(id,X(x)+8,Y(y)+12)}}
function renderList(){const tb=$('#devices tbody');tb.innerHTML='';const now=Date.now();
 for(const [id,d] of Object.entries(state.devices)){const tr=document.createElement('tr');if(id===state.selected)tr.className='sel';
  const age=d.last?((now-Date.parse(d.last.timestamp_generated))/1000).toFixed(0)+' s':'—';
  // device ids are the devices' own strings: text, never markup
  for(const text of [id,age,d.last&&d.last.accuracy?d.last.accuracy.toFixed(2)+' m':'—']){const td=document.createElement('td');td.textContent=text;tr.appendChild(td)}
  tr.onclick=()=>{state.selected=id;renderList();draw()};tb.appendChild(tr)}}
$('#map').onclick=async e=>{if(!state.selected||!state.venue)return;const d=state.devices[state.selected];if(!d.last||!d.last.position)return;
 const {inv}=scale(),r=$('#map').getBoundingClientRect(),[x,y]=inv(e.clientX-r.left,e.clientY-r.top);const [fx,fy]=d.last.position.coordinates;
 try{const route=await api('/venues/'+state.venue.id+'/routes',{method:'POST',body:JSON.stringify({from:{x_m:fx,y_m:fy},to:{point:{x_m:x,y_m:y}}})});
  state.route=route.waypoints||null;$('#route').textContent=route.success===false?route.reason:'route: '+(route.length_m||0).toFixed(2)+' m';draw()}
 catch(err){$('#route').textContent='route: '+err.message}};
keyInput.onchange=loadVenues;$('#venue').onchange=pickVenue;window.onresize=draw;setInterval(renderList,1000);if(keyInput.value)loadVenues();
</script></body></html>
"""


@router.get("/dashboard", response_class=HTMLResponse)
def dashboard() -> HTMLResponse:
    """The fleet dashboard page (module docstring); its data calls need a viewer key."""
    # connect-src 'self' covers the page's own ws:/wss: origin (CSP Level 3): no other host can be reached,
    # so even injected script could not send the viewer key elsewhere
    csp = "default-src 'self' 'unsafe-inline'; connect-src 'self'"
    return HTMLResponse(PAGE, headers={"Cache-Control": "no-cache", "Content-Security-Policy": csp})
