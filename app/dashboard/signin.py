"""The sign-in page shown at ``/viser/`` to a browser without a session, and the forced change of
the one-time first-start password (``users.must_change_password``).

One static page (its one inline script is allowed by hash in the dashboard's CSP,
``app.dashboard.proxy.page_script_hashes``): it posts to ``/api/auth/login`` and, where the
answer says so (or the page is served in change mode), to ``/api/auth/password``. Errors are
said in words, not status codes.
"""

from __future__ import annotations

from typing import Literal

SIGN_IN_SCRIPT = """const $=(id)=>document.getElementById(id);
const say=(text)=>{$("e").textContent=text;};
const plain=(status,what)=>({401:what==="login"?"Wrong user name or password.":
"The current password is wrong.",403:"This browser may not sign in here (check the address).",
422:"The new password needs at least 12 characters and must differ from the old one.",
429:"Too many attempts. Wait a minute, then try again."})[status]||
("The server could not "+(what==="login"?"sign you in":"change the password")+
" (error "+status+"). Try again or ask your administrator.");
const change=(current)=>{$("f").hidden=true;$("change").hidden=false;
if(current){$("cp").value=current;$("cpl").hidden=true;}
$("np").focus();say("");$("why").hidden=false;};
const post=async(url,body)=>{try{return await fetch(url,{method:"POST",
headers:{"content-type":"application/json"},body:JSON.stringify(body)});}
catch(err){say("The server cannot be reached. Check the network and try again.");return null;}};
$("f").onsubmit=async(ev)=>{ev.preventDefault();say("Signing in ...");
const r=await post("/api/auth/login",{username:$("u").value,password:$("p").value});
if(r===null)return;if(!r.ok){say(plain(r.status,"login"));return;}
const me=await r.json();if(me.must_change_password){change($("p").value);}
else{location.replace("/viser/");}};
$("change").onsubmit=async(ev)=>{ev.preventDefault();
if($("np").value!==$("np2").value){say("The two new passwords are not the same.");return;}
if($("np").value.length<12){say("The new password needs at least 12 characters.");return;}
say("Changing the password ...");
const r=await post("/api/auth/password",{current_password:$("cp").value,
new_password:$("np").value});if(r===null)return;
if(!r.ok){say(plain(r.status,"change"));return;}location.replace("/viser/");};
if(document.body.dataset.mode==="change"){change("");}
else if(location.search.indexOf("signed-out")>=0){say("You are signed out.");}
"""

_STYLE = """body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;
background:#eef2f6;color:#1d2733}main{max-width:380px;margin:8vh auto;background:#fff;
border-radius:10px;padding:28px 32px;box-shadow:0 2px 14px rgba(0,0,0,.12)}
h1{font-size:1.5em;margin:0 0 4px}p.sub{margin:0 0 20px;color:#5a6773;font-size:.95em}
label{display:block;font-size:.9em;margin:12px 0 4px;color:#33414e}
input{width:100%;box-sizing:border-box;padding:9px 10px;border:1px solid #b9c3cc;
border-radius:6px;font-size:1em}button{margin-top:18px;width:100%;padding:10px;border:0;
border-radius:6px;background:#1f5fa8;color:#fff;font-size:1em;cursor:pointer}
button:hover{background:#174c88}#e{min-height:1.3em;margin:14px 0 0;color:#b00020}
#why{font-size:.9em;color:#33414e;background:#fff7e0;padding:8px 10px;border-radius:6px}"""

SIGN_IN_PAGE = f"""<!doctype html><html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>kneebrace: sign in</title><style>{_STYLE}</style></head><body data-mode="MODE">
<main><h1>kneebrace</h1><p class="sub">Knee brace dashboard for clinicians</p>
<form id="f"><label for="u">User name</label><input id="u" autocomplete="username" required>
<label for="p">Password</label><input id="p" type="password" autocomplete="current-password"
required><button type="submit">Sign in</button></form>
<form id="change" hidden><p id="why" hidden>This is the first sign-in with the one-time
password. Choose your own password (at least 12 characters) to continue.</p>
<div id="cpl"><label for="cp">Current (one-time) password</label><input id="cp"
type="password" autocomplete="current-password"></div>
<label for="np">New password</label><input id="np" type="password" autocomplete="new-password"
minlength="12"><label for="np2">New password again</label><input id="np2" type="password"
autocomplete="new-password" minlength="12"><button type="submit">Change password and
continue</button></form><p id="e" role="alert"></p></main>
<script>{SIGN_IN_SCRIPT}</script></body></html>"""


def sign_in_page(mode: Literal["sign-in", "change"] = "sign-in") -> str:
    """The page; ``change`` opens on the password-change form (a signed-in user who still has
    the one-time password). The inline script is the same in both modes (one CSP hash)."""
    return SIGN_IN_PAGE.replace('data-mode="MODE"', f'data-mode="{mode}"', 1)
